"""``sncm study pack`` and the converged study's report parts, on a study folder laid out as the
converged study lays it out (``sncm study assemble``; a shell script before: two arms x two seeds,
curve points, a curve-only seed), its rows real records of the project's committed evaluations with outcomes redrawn per run."""

from __future__ import annotations

import gzip
import json
import random
import shutil
from pathlib import Path

import pytest

from sncm.workflows.cli import main as sncm_main
from sncm.workflows.study_pack import PackError, pack

RESULTS = Path(__file__).resolve().parents[2] / "benchmarks" / "results"
STUDY = RESULTS / "study_converged"


def _rows(path: Path, n: int) -> list[dict]:
    with gzip.open(path, "rt") as fh:
        return [json.loads(line) for line in fh.read().splitlines()[:n]]


def _write(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def _redraw(rows: list[dict], key: str, p: float, rng: random.Random) -> list[dict]:
    return [{**r, key: rng.random() < p} for r in rows]


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    """A finished converged-study folder: arms cil (weaker) and sncm, seeds 0 and 1 to the end point,
    seed 3 curve-only; sncm-s1 unfinished (no done.json) on purpose for one check."""
    root = tmp_path_factory.mktemp("checkout")
    out = root / "runs" / "study"
    out.mkdir(parents=True)
    for name in ("study.json", "protocol.json"):
        (out / name).write_text((STUDY / name).read_text())
    probes = _rows(RESULTS / "junctions_expert" / "probes.jsonl.gz", 60)
    corl = _rows(RESULTS / "nocrash" / "policy_v3" / "corl_t4" / "episodes.jsonl.gz", 30)
    nocrash = [r for r in _rows(RESULTS / "nocrash" / "policy_v3" / "nocrash" / "episodes.jsonl.gz", 2700)]
    nocrash = [r for r in nocrash if r["task"] in ("regular", "dense") and r["condition"] == "training"][:80]
    rng = random.Random(0)
    p = {"cil": 0.4, "sncm": 0.8}
    for arm in ("cil", "sncm"):
        for seed in (0, 1, 3):
            group = "curve_runs" if seed == 3 else "runs"
            job = out / group / f"{arm}-s{seed}"
            train = job / "recipe" / "train"
            train.mkdir(parents=True)
            (train / "train.csv").write_text("step,action,matching\n50,0.1,0.2\n")
            (train / "val.csv").write_text("step,action,matching\n1800,0.03,0.1\n")
            (train / "checkpoints").mkdir()
            (train / "checkpoints" / "step_0001800.pt").write_bytes(b"\0" * 64)  # a model: left out
            (job / "recipe" / "data" / "expert").mkdir(parents=True)
            (job / "recipe" / "data" / "expert" / "data_00000.h5").write_bytes(b"\0" * 64)
            (job / "recipe" / "bundle").mkdir()
            (job / "recipe" / "bundle" / "manifest.json").write_text("{}")
            (job / "recipe" / "settings.txt").write_text(f"version=3 seed={seed} out={out}/{group}\n")
            (job / "recipe.log").write_text(f"=== train to step 1800 in {job}\n")
            steps = (1800,) if seed == 3 else (1800, 3600)
            for step in steps:
                _write(
                    job / "curve" / str(step) / "junctions" / "probes.jsonl",
                    _redraw(probes, "followed", p[arm], rng),
                )
                (job / "curve" / str(step) / "bundle").mkdir(parents=True)
                (job / "curve" / str(step) / "bundle" / "manifest.json").write_text("{}")
            if seed != 3:
                _write(job / "junctions" / "probes.jsonl", _redraw(probes, "followed", p[arm], rng))
                _write(job / "bench" / "episodes.jsonl", _redraw(corl, "success", p[arm], rng))
                _write(job / "nocrash" / "episodes.jsonl", _redraw(nocrash, "success", p[arm], rng))
                (job / "nocrash" / "serve.log").write_text(f"serving {job}/recipe/bundle\n")
            if (arm, seed) != ("sncm", 1):
                done = {
                    "arm": arm,
                    "seed": seed,
                    "kind": "curve" if seed == 3 else "end",
                    "best_step": steps[-1],
                }
                done |= {"val_action": 0.02 + 0.001 * seed, "final_checkpoint": "step_0003600.pt"}
                (job / "done.json").write_text(json.dumps(done))
    return out


def test_pack_keeps_the_records_and_leaves_data_models_and_host_paths_out(study, tmp_path):
    dest = tmp_path / "packed"
    got = pack(study, dest)
    assert got["packed"] == [
        "runs/cil-s0",
        "runs/cil-s1",
        "runs/sncm-s0",
        "curve_runs/cil-s3",
        "curve_runs/sncm-s3",
    ]
    assert got["unfinished"] == ["runs/sncm-s1"]
    job = dest / "runs" / "cil-s0"
    assert (job / "nocrash" / "episodes.jsonl.gz").exists() and not (
        job / "nocrash" / "episodes.jsonl"
    ).exists()
    assert (job / "curve" / "3600" / "junctions" / "probes.jsonl.gz").exists()
    assert (job / "recipe" / "train" / "val.csv").exists() and (job / "recipe.log").exists()
    names = {p.name for p in dest.rglob("*")}
    assert not names & {"checkpoints", "data", "bundle", "serve.log", "step_0001800.pt", "manifest.json"}
    texts = [p.read_text() for p in dest.rglob("*") if p.suffix in (".txt", ".log", ".json")]
    assert all(str(study) not in t and str(study.parent.parent) not in t for t in texts)
    assert "out=runs/study/runs" in (job / "recipe" / "settings.txt").read_text()  # made relative
    before = {p: p.read_bytes() for p in dest.rglob("*") if p.is_file()}
    pack(study, dest)  # packed again: the same bytes (gzip without a timestamp)
    assert {p: p.read_bytes() for p in dest.rglob("*") if p.is_file()} == before


def test_bundles_go_with_the_end_point_jobs_and_outlive_a_repack_without_them(study, tmp_path):
    served = study / "runs" / "cil-s0" / "recipe" / "bundle"
    (served / "manifest.json").write_text(json.dumps({"training": {"data": f"{study}/runs/cil-s0/data"}}))
    (served / "perception.onnx").write_bytes(b"\x08onnx" * 100)
    dest = tmp_path / "packed"
    assert sncm_main(["study", "pack", str(study), str(dest), "--bundles"]) == 0
    b = dest / "runs" / "cil-s0" / "bundle"
    assert (b / "perception.onnx").read_bytes() == (served / "perception.onnx").read_bytes()
    assert str(study) not in (b / "manifest.json").read_text()  # its paths made relative
    assert json.loads((b / "manifest.json").read_text())["training"]["data"] == "runs/study/runs/cil-s0/data"
    assert not list((dest / "curve_runs").rglob("manifest.json"))  # curve-only jobs: records only
    assert not list((dest / "runs" / "cil-s0" / "curve").rglob("manifest.json"))  # curve points' bundles not
    # the machine is gone: the job's bundle is not there to pack again, and the committed one stays
    shutil.rmtree(served)
    pack(study, dest)
    assert (b / "perception.onnx").exists() and (dest / "runs" / "cil-s0" / "done.json").exists()
    assert not list(dest.glob(".*"))  # nothing left over beside the jobs


def test_pack_refuses_host_paths_outside_the_checkout_and_another_studys_folder(study, tmp_path):
    dest = tmp_path / "packed"
    pack(study, dest)
    other = json.loads((dest / "study.json").read_text()) | {"steps": 1}
    (dest / "study.json").write_text(json.dumps(other))
    with pytest.raises(PackError, match="another study"):
        pack(study, dest)
    log = study / "runs" / "cil-s0" / "recipe.log"
    keep = log.read_text()
    try:
        log.write_text("scratch in /tmp/pytest-of-x/y\n")
        with pytest.raises(PackError, match=r"recipe.log: names a path of this machine"):
            pack(study, tmp_path / "fresh")
    finally:
        log.write_text(keep)
    assert sncm_main(["study", "pack", str(tmp_path / "nothing"), str(tmp_path / "x")]) == 2


def test_the_report_rebuilds_from_the_packed_records_with_the_converged_parts(study, tmp_path, capsys):
    dest = tmp_path / "packed"
    assert sncm_main(["study", "pack", str(study), str(dest)]) == 0
    assert sncm_main(["study", "report", str(study), "--out", str(tmp_path / "a"), "--no-figures"]) == 0
    assert sncm_main(["study", "report", str(dest), "--out", str(tmp_path / "b"), "--no-figures"]) == 0
    capsys.readouterr()
    a, b = (json.loads((tmp_path / x / "results.json").read_text()) for x in ("a", "b"))
    for key in (
        "success",
        "junction",
        "nocrash",
        "learning_curve",
        "learning_curve_paired",
        "validation_mse",
    ):
        assert a[key] == b[key], key  # the tables come from the packed records alone
    assert a["seeds"] == {"cil": [0, 1], "sncm": [0]}  # sncm-s1 unfinished
    lc = a["learning_curve"]
    assert lc["cil"]["1800"]["seeds"] == 3 and lc["cil"]["3600"]["seeds"] == 2  # curve-only seed at 1800
    paired = a["learning_curve_paired"]["sncm - cil"]
    assert paired["1800"]["seeds"] == 2 and paired["3600"]["seeds"] == 1  # seeds both arms have
    assert paired["1800"]["turn_follow"][0] > 0  # sncm drawn to follow more
    assert a["validation_mse"]["cil"]["per_seed"] == {"0": 0.02, "1": 0.021}
    ends = a["nocrash_endings"]["cil"]
    assert sum(sum(cell.values()) for cell in ends.values()) == 2 * 80
    md = (tmp_path / "b" / "report.md").read_text()
    assert "## Primary endpoint (named before the first result)" in md
    # three of the protocol's seeds and two curve-only ones, one of them unfinished: no verdict, and why
    assert (
        "## Completeness: the study is not complete" in md and "No verdict: the study is not complete" in md
    )
    gaps = a["completeness"]["gaps"]
    assert gaps == ["not finished: cil-s2, sncm-s1, sncm-s2, cil-s4 (curve only), sncm-s4 (curve only)"], gaps
    assert a["primary"]["paired"] is not None  # the figure is there; the sentence waits for the jobs
    assert "| **sncm - cil** (paired, points) |" in md  # the junction table's paired row
    assert "| **sncm - cil**, turns (paired, points) |" in md and "## Validation action MSE" in md
    assert "How the episodes ended" in md and "the final checkpoint exported and served" in md
    assert "D_B of the served steering" not in md  # no run was watched by the monitor
