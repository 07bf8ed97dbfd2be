"""The recipes as experiment files: every file under experiments/ loads (full and QUICK) and every
stage's command resolves; the converged study's file writes the committed study's settings; the
study's QUICK variant runs end to end into a report (the NoCrash recipe's stages per cell: traffic
demonstrations, DAgger rounds, training continued across stages, the curve, the end point)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sncm.workflows import experiment as ex
from sncm.workflows.study_assemble import parsers, study_documents

ROOT = Path(__file__).resolve().parents[2]
EXPERIMENTS = sorted((ROOT / "experiments").glob("*.toml"))
STUDY = ROOT / "experiments" / "study_converged.toml"
COMMITTED = ROOT / "benchmarks" / "results" / "study_converged"


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: p.stem)
@pytest.mark.parametrize("quick", [False, True], ids=["full", "quick"])
def test_every_experiment_file_loads_and_every_command_resolves(path, quick, tmp_path):
    exp = ex.load(path, quick=quick)
    folders = {s.name: tmp_path / s.name for s in exp.stages}
    for s in exp.stages:
        for need in s.needs:  # a {last:...} field needs a file to point at
            (folders[need] / "checkpoints").mkdir(parents=True, exist_ok=True)
            (folders[need] / "checkpoints" / "step_0000001.pt").touch()
        cmd = ex.command(s, exp.settings, tmp_path / "out", folders)
        assert cmd[0] in ex.COMMANDS and not any("{" in c for c in cmd), (s.name, cmd)


def _study_documents(quick: bool = False) -> tuple[dict, dict]:
    exp = ex.load(STUDY, quick=quick)
    folders = {s.name: Path("/runs") / s.name for s in exp.stages}
    stage = next(s for s in exp.stages if s.name == "study")
    argv = ex.command(stage, exp.settings, Path("/runs/study"), folders)
    args = parsers()[1].parse_args(argv[3:])  # after "sncm study assemble"
    cells = {s.name: dict(s.values) for s in exp.stages}
    jobs = [cells[Path(j).name] for j in args.job_dirs]
    curve = [cells[Path(j).name] for j in args.curve_job_dirs]
    return study_documents(args, jobs, curve)


def test_the_study_file_reproduces_the_committed_studys_settings():
    study, protocol = _study_documents()
    committed_study = json.loads((COMMITTED / "study.json").read_text())
    committed_protocol = json.loads((COMMITTED / "protocol.json").read_text())
    # paths of the recordings, the commit, and two facts of how the committed study was run (by the
    # shell script, which adopted the recipe's own seed-0 run as sncm-s0) are not settings
    for doc in (study, committed_study):
        for k in ("data", "val", "commit", "dirty"):
            doc.pop(k)
    for doc in (protocol, committed_protocol):
        doc.pop("recipe")
        doc.pop("adopted_sncm_s0")
    assert study == committed_study
    assert protocol == committed_protocol


def test_the_study_frozen_and_its_cells():
    exp = ex.load(STUDY)
    assert exp.frozen
    names = [s.name for s in exp.stages]
    assert [n for n in names if n.startswith("job@")] == [
        f"job@{arm}-seed{seed}" for arm in ("cil", "sncm") for seed in (0, 1, 2)
    ]
    assert [n for n in names if n.startswith("train1@")][-4:] == [
        "train1@cil-seed3",
        "train1@cil-seed4",
        "train1@sncm-seed3",
        "train1@sncm-seed4",
    ]
    assert not any(n.startswith("train2@") and n.endswith(("seed3", "seed4")) for n in names)  # curve only
    recipe = {s.name: s.run for s in ex.load(ROOT / "experiments" / "nocrash_recipe.toml").stages}
    for s in exp.stages:  # the study trains with the recipe's own stages
        base = s.name.split("@")[0]
        if base in recipe:
            assert s.run == recipe[base], base


@pytest.mark.long
def test_the_studys_quick_variant_runs_into_a_report(tmp_path):
    root = tmp_path / "study"
    cmd = [
        sys.executable,
        "-m",
        "sncm.workflows.cli",
        "experiment",
        "run",
        str(STUDY),
        "--quick",
        "--out",
        str(root),
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=1500)
    assert out.returncode == 0, out.stderr[-3000:] + out.stdout[-2000:]
    (study,) = root.glob("study-*")
    (report,) = root.glob("report-*")
    assert json.loads((study / "study.json").read_text())["arms"] == ["sncm"]
    job = study / "runs" / "sncm-s0"
    done = json.loads((job / "done.json").read_text())
    assert (done["kind"], done["best_step"], done["matching_weight"]) == ("end", 5, 0.1)
    for part in (
        "curve/2/junctions",
        "curve/3/junctions",
        "curve/4/junctions",
        "junctions",
        "bench",
        "nocrash",
    ):
        assert (job / part).exists(), part
    assert '"split": "test"' in (job / "nocrash" / "results.json").read_text()  # the end point: test routes
    rows = (job / "train" / "train.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in rows[1:]][-1] == 5  # three training stages, one curve
    (r2,) = root.glob("round2@sncm-seed0-*")
    assert list(r2.glob("data_*.h5"))  # the second DAgger round, driven by its own policy
    curve = json.loads((study / "curve_runs" / "sncm-s1" / "done.json").read_text())
    assert (curve["kind"], curve["best_step"]) == ("curve", 2)
    text = (report / "report.md").read_text()
    assert "## NoCrash success" in text and "## Learning curve" in text
    assert (root / "settings.lock.json").exists()  # frozen at its first result
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "running" not in again.stdout  # everything kept
    changed = subprocess.run([*cmd, "--set", "seed=3"], capture_output=True, text=True, timeout=300)
    assert changed.returncode == 2 and "changed after its first result" in changed.stderr
