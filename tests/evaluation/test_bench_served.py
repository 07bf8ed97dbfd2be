"""sncm-bench driving a served policy: the CLI starts sncm-serve from a bundle, and the results
equal those of the same bundle run in this process; resume, report and compare work on them."""

from __future__ import annotations

import json

import pytest

from sncm.clients.agent import DrivingAgent, PostProcessConfig
from sncm.evaluation.bench import main
from sncm.evaluation.harness import AgentDriver, Scene, run_episode
from sncm.evaluation.protocol import Protocol, build_episodes

pytestmark = pytest.mark.slow  # end-to-end: `make test-fast` leaves this module out

ARGS = [
    "--tasks",
    "straight",
    "--conditions",
    "new_town_weather",
    "--episodes",
    "1",
    "--workers",
    "1",
    "--no-progress",
]


class InProcess:
    """The bundle's graphs called directly (the service's Policy, onnxruntime), no HTTP."""

    def __init__(self, policy):
        self.policy = policy

    def act(self, frame, speed, command):
        import numpy as np

        out = self.policy.act(frame[None], np.array([speed], np.float32), np.array([int(command)]))
        return tuple(float(v) for v in out[0])


def _comparable(rec):
    return {k: v for k, v in rec.items() if k not in ("wall_s", "policy", "run_key")}


@pytest.fixture(scope="module")
def bench_runs(tmp_path_factory, tiny_bundle):
    out = tmp_path_factory.mktemp("bench")
    assert main([*ARGS, "--bundle", str(tiny_bundle), "--out", str(out / "served"), "--name", "tiny"]) == 0
    assert main([*ARGS, "--policy", "expert", "--out", str(out / "expert")]) == 0
    return out


def test_served_over_grpc_equals_over_http(bench_runs, tiny_bundle):
    """The same seeded episodes driven through the Open Inference Protocol's gRPC ModelInfer (the
    GrpcActClient) end exactly as over /act: every record field but the timing and the run key."""
    pytest.importorskip("grpc", reason="the grpc extra (in dev: make test has it)")
    grpc_out = bench_runs / "grpc"
    argv = [
        *ARGS,
        "--bundle",
        str(tiny_bundle),
        "--transport",
        "grpc",
        "--out",
        str(grpc_out),
        "--name",
        "tiny",
    ]
    assert main(argv) == 0
    rows = {
        name: {
            r["id"]: r
            for r in map(json.loads, (bench_runs / name / "episodes.jsonl").read_text().splitlines())
        }
        for name in ("served", "grpc")
    }
    assert sorted(rows["grpc"]) == sorted(rows["served"]) and rows["grpc"]
    for key, rec in rows["grpc"].items():
        assert _comparable(rec) == _comparable(rows["served"][key])
    res = json.loads((grpc_out / "results.json").read_text())
    assert res["policy"]["transport"] == "grpc" and res["policy"]["grpc_target"].startswith("127.0.0.1:")
    assert rows["grpc"][key]["run_key"] != rows["served"][key]["run_key"]  # the wire is part of the run key


def test_transport_flags_are_checked(tmp_path, capsys):
    for argv, says in [
        (["--policy", "expert", "--transport", "grpc"], "served policy"),
        (["--url", "http://127.0.0.1:9", "--transport", "grpc"], "--grpc-target"),
        (["--url", "http://127.0.0.1:9", "--grpc-target", "127.0.0.1:9"], "needs --transport grpc"),
    ]:
        with pytest.raises(SystemExit) as info:
            main([*ARGS, *argv, "--out", str(tmp_path / "x")])
        assert says in str(info.value)


def test_served_over_http_equals_the_bundle_in_process(bench_runs, in_process):
    served = [json.loads(x) for x in (bench_runs / "served" / "episodes.jsonl").read_text().splitlines()]
    specs = build_episodes(Protocol(tasks=("straight",), conditions=("new_town_weather",), episodes=1))
    assert sorted(r["id"] for r in served) == sorted(s.id for s in specs)
    driver = AgentDriver(DrivingAgent(InProcess(in_process), PostProcessConfig()), "tiny")
    scene = Scene()
    local = {s.id: run_episode(s, driver, scene).to_row() for s in specs}
    for rec in served:
        assert _comparable(rec) == _comparable(local[rec["id"]])
        assert rec["steps"] > 10  # it really drove


def test_outputs_resume_report_and_compare(bench_runs, capsys):
    res = json.loads((bench_runs / "served" / "results.json").read_text())
    assert res["format"] == "sncm-bench/1" and res["finished"] == res["episodes_total"] == 2
    assert res["policy"]["model_version"] == "tiny" and res["policy"]["name"] == "tiny"
    assert res["post_process"] == {
        "brake_threshold": 0.1,
        "drop_brake_when_throttle": True,
        "speed_cap_ms": 10.0,
        "avoid_stopping": True,
    }
    for name in ("report.md", "success.png", "confusion.png"):
        assert (bench_runs / "served" / name).stat().st_size > 0
    assert (bench_runs / "served" / "serve.log").exists()  # the server's log (quiet unless it fails)
    md = (bench_runs / "served" / "report.md").read_text()
    assert "| Method | New town & weather T1 |" in md and "command \\ exit taken" in md
    expert = json.loads((bench_runs / "expert" / "results.json").read_text())
    assert expert["summary"]["overall"]["success_pct"] == 100.0 and expert["post_process"] is None

    capsys.readouterr()
    assert main([*ARGS, "--policy", "expert", "--out", str(bench_runs / "expert")]) == 0  # all there: resumes
    again = json.loads((bench_runs / "expert" / "results.json").read_text())
    assert again["resumed"] == 2 and again["summary"] == expert["summary"]

    capsys.readouterr()
    a, b = bench_runs / "expert" / "results.json", bench_runs / "served" / "results.json"
    assert main(["compare", str(a), str(b), "--out", str(bench_runs / "cmp.md")]) == 0
    text = capsys.readouterr().out
    assert "| expert |" in text and "| tiny |" in text and "B - A" in text
    diff = 100.0 - res["summary"]["overall"]["success_pct"]
    assert f"| all conditions | all tasks | 100.0 | {res['summary']['overall']['success_pct']:.1f} |" in text
    assert diff >= 0

    assert main(["report", str(b), "--out", str(bench_runs / "redrawn")]) == 0
    assert (bench_runs / "redrawn" / "success.png").exists()


def test_bad_arguments_exit_2(tmp_path, capsys):
    assert main(["--policy", "expert", "--out", str(tmp_path), "--episodes", "0"]) == 2
    assert "episodes" in capsys.readouterr().err
    assert main(["compare", str(tmp_path / "missing.json"), str(tmp_path / "missing.json")]) == 2
    assert (
        main(
            [
                "--bundle",
                str(tmp_path),
                "--out",
                str(tmp_path / "o"),
                "--tasks",
                "straight",
                "--conditions",
                "new_town_weather",
                "--episodes",
                "1",
            ]
        )
        == 2
    )
    assert "sncm-serve" in capsys.readouterr().err
