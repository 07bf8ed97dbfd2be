"""benchmarks/nocrash_recipe.sh, QUICK, and benchmarks/study_converged.sh built on its run (one module:
the study adopts the recipe's run instead of training its own, which keeps the pair within minutes)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_nocrash_recipe_and_the_converged_study_on_it_run_quick(run_script, bench, tmp_path) -> None:
    env = {"QUICK": "1", "R": str(tmp_path / "recipe")}
    out = run_script(["bash", str(bench / "nocrash_recipe.sh")], timeout=600, env=env)
    assert re.search(r"=== \S+ done", out), out[-2000:]
    r = tmp_path / "recipe"
    assert list((r / "data" / "r2").glob("data_*.h5")) and (r / "bundle" / "manifest.json").exists()
    doc = (r / "nocrash_val" / "results.json").read_text()
    assert '"split": "validation"' in doc  # the recipe is judged on validation routes, never on test ones

    # the study: sncm-s0 adopted from the run above (evaluated only), seed 1 trained to the curve's first point
    study = tmp_path / "study"
    env = {"QUICK": "1", "OUT": str(study), "DEMOS_DIR": str(r), "ADOPT": str(r)}
    env |= {"ARMS": "sncm", "SEEDS": "0", "CURVE_SEEDS": "1"}
    out = run_script(["bash", str(bench / "study_converged.sh")], timeout=600, env=env)
    assert "sncm-s1 recipe (seed 1, w_a 0.1 UNTIL=s1)" in out and "sncm-s0 recipe" not in out  # adopted
    job = study / "runs" / "sncm-s0"
    for part in ("curve/2/junctions", "curve/3/junctions", "junctions", "bench", "nocrash"):
        assert (job / part / "done").exists(), part
    assert '"split": "test"' in (job / "nocrash" / "results.json").read_text()  # the end point: test routes
    # the curve's checkpoints 2 and 3 are the ones DAgger rounds 1 and 2 exported: copied, not exported again
    for step, rnd in ((2, 1), (3, 2)):
        log = (job / "curve" / str(step) / "export.log").read_text()
        assert log.startswith("copied ") and f"/bundle_r{rnd}: the recipe's export" in log, log
        assert (job / "curve" / str(step) / "bundle" / "manifest.json").read_bytes() == (
            r / f"bundle_r{rnd}" / "manifest.json"
        ).read_bytes()
    assert "copied" not in (study / "curve_runs" / "sncm-s1" / "curve" / "2" / "export.log").read_text()
    done = json.loads((job / "done.json").read_text())
    assert (done["arm"], done["seed"], done["kind"], done["best_step"]) == ("sncm", 0, "end", 4)
    curve = json.loads((study / "curve_runs" / "sncm-s1" / "done.json").read_text())
    assert (curve["kind"], curve["best_step"]) == ("curve", 2)  # UNTIL=s1 stopped at the first point
    protocol = json.loads((study / "protocol.json").read_text())
    assert protocol["primary_endpoint"].startswith("NoCrash regular success, test routes")

    again = run_script(["bash", str(bench / "study_converged.sh")], timeout=120, env=env)
    assert "===" in again and "recipe (" not in again and "junction test" not in again  # all kept
    changed = subprocess.run(
        ["bash", str(bench / "study_converged.sh")],
        capture_output=True,
        text=True,
        env={**os.environ, "PY": sys.executable, **env, "ARMS": "cil sncm"},
        timeout=120,
    )
    assert changed.returncode == 2 and "arms differ" in changed.stderr  # the settings are fixed
    report = run_script(
        [
            sys.executable,
            "-m",
            "sncm.workflows.cli",
            "study",
            "report",
            str(study),
            "--out",
            str(study / "report"),
        ],
        timeout=300,
    )
    text = (study / "report" / "report.md").read_text()
    assert "## NoCrash success" in text and "## Learning curve" in text, report[-2000:]
    assert (study / "report" / "learning_curve.png").exists()
