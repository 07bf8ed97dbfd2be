"""benchmarks/nocrash_recipe.sh, QUICK."""

from __future__ import annotations

import re

import pytest


@pytest.mark.slow
def test_nocrash_recipe_script_runs_quick(run_script, bench, tmp_path) -> None:
    env = {"QUICK": "1", "R": str(tmp_path / "recipe")}
    out = run_script(["bash", str(bench / "nocrash_recipe.sh")], timeout=600, env=env)
    assert re.search(r"=== \S+ done", out), out[-2000:]
    r = tmp_path / "recipe"
    assert list((r / "data" / "r2").glob("data_*.h5")) and (r / "bundle" / "manifest.json").exists()
    doc = (r / "nocrash_val" / "results.json").read_text()
    assert '"split": "validation"' in doc  # the recipe is judged on validation routes, never on test ones
