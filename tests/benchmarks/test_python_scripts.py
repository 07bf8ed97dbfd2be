"""Every Python script under benchmarks/ has a smoke run (the long recipes are experiment files: tests/workflows)."""

from __future__ import annotations

import sys

import pytest

# script -> (arguments; {FIXTURE} names are filled in, text its output must contain)
QUICK: dict[str, tuple[list[str], str]] = {
    "bench_export.py": (["--rounds", "1", "--seconds", "0.02", "--no-int8"], "1-frame latency"),
    "bench_handler.py": (["--bundle", "{bundle}", "--n", "20", "--repeats", "1"], "gRPC ModelInfer handler"),
    "bench_handoff.py": (["--bundle", "{bundle}", "--n", "20"], "ms"),
    "bench_liveness.py": (["--bundle", "{bundle}", "--seconds", "1", "--clients", "1"], "p99"),
    "bench_monitor.py": (
        ["--bundle", "{bundle}", "--out", "{tmp}/monitor", "--quick", "--workers", "1"],
        "traffic:",
    ),
    # the Ray configurations start clusters (tests/evaluation/test_ray.py drives one): the smoke run times the local one
    "bench_ray.py": (["--routes", "1", "--rounds", "1", "--configs", "workers2"], "| workers2 |"),
    "bench_network_expert.py": (
        ["--towns", "curves01", "--repetitions", "1", "--limit", "1", "--out", "{tmp}/network"],
        '"groups"',
    ),
    "bench_reader.py": (["--files", "1", "--batch", "4", "--batches", "2", "--workers", "0"], "frames/s"),
    "bench_recipe.py": (
        ["--data", "{data}", "--val", "{val}", "--out", "{tmp}/recipe", "--minutes", "0", "--steps", "2"]
        + ["--variants", "base", "--no-junctions"],
        "| base |",
    ),
    "bench_service.py": (  # both transports, pinned: the issue-23 figures' form ("  grpc  " = its rows)
        ["--bundle", "{bundle}", "--seconds", "0.5", "--clients", "1", "--no-json", "--grpc", "--pin"],
        "  grpc       1",
    ),
    "bench_simulator.py": (["--steps", "20", "--routes", "1"], "steps/s"),
    "bench_training.py": (["--batch", "4", "--steps", "1", "--rounds", "1", "--threads", "1"], "samples/s"),
    "soak_service.py": (
        ["--bundle", "{bundle}", "--seconds", "3", "--rate", "10", "--workers", "1", "--reloads", "1"],
        "RSS",
    ),
}


def test_every_benchmark_script_has_a_smoke_run(bench) -> None:
    scripts = sorted(p.name for p in bench.iterdir() if p.suffix in (".py", ".sh"))
    # the long recipes are experiment files (experiments/*.toml, tests/workflows), not shell scripts
    assert scripts == sorted(QUICK), "a benchmarks/ script without a smoke run here"


@pytest.mark.slow
@pytest.mark.parametrize("script", sorted(QUICK))
def test_python_benchmark_runs_quick(
    run_script, bench, script, tmp_path, tiny_bundle, tiny_data_dir, tiny_val_dir
) -> None:
    args, expect = QUICK[script]
    fill = {
        "bundle": str(tiny_bundle),
        "tmp": str(tmp_path),
        "data": str(tiny_data_dir),
        "val": str(tiny_val_dir),
    }
    out = run_script([sys.executable, str(bench / script), *(a.format(**fill) for a in args)], timeout=300)
    assert expect in out, f"{script}: no {expect!r} in its output:\n{out[-2000:]}"
    assert "machine:" in out, f"{script} does not name its machine"
