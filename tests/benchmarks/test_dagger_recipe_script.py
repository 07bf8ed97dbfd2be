"""benchmarks/dagger_recipe.sh, QUICK."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest


@pytest.mark.slow
def test_dagger_recipe_script_runs_quick(run_script, bench, tmp_path, tiny_data_dir, tiny_val_dir) -> None:
    # the script resumes a trainer's step_*.pt; QUICK trains the tiny preset, so start from one
    train = Path(sys.executable).parent / "sncm-train"
    args = ["--data", str(tiny_data_dir), "--val", str(tiny_val_dir), "--out", str(tmp_path / "start")]
    run_script(
        [str(train), *args, "--config", "tiny", "--steps", "2", "--ckpt-every", "1", "--no-progress"], 300
    )
    start = tmp_path / "start" / "checkpoints" / "step_0000002.pt"
    env = {
        "QUICK": "1",
        "R": str(tmp_path / "dagger"),
        "START": str(start),
        "EXPERT": str(tiny_data_dir),
        "VAL": str(tiny_val_dir),
    }
    out = run_script(["bash", str(bench / "dagger_recipe.sh")], timeout=500, env=env)
    assert "=== " in out and re.search(r"=== \S+ done", out), out[-2000:]
    assert (tmp_path / "dagger" / "junctions" / "junctions.json").exists()
    assert (tmp_path / "dagger" / "corl10" / "episodes.jsonl").exists()
