"""benchmarks/monitor_panel.sh, QUICK."""

from __future__ import annotations

import pytest


@pytest.mark.slow
def test_monitor_panel_script_runs_quick(run_script, bench, tmp_path, tiny_data_dir, tiny_val_dir) -> None:
    # the recordings are the suite's tiny CIL folders (DATA, VAL): collecting takes minutes
    env = {
        "QUICK": "1",
        "R": str(tmp_path / "panel"),
        "DATA": str(tiny_data_dir),
        "VAL": str(tiny_val_dir),
    }
    run_script(["bash", str(bench / "monitor_panel.sh")], timeout=400, env={**env, "STAGE": "train"})
    out = run_script(["bash", str(bench / "monitor_panel.sh")], timeout=400, env={**env, "STAGE": "export"})
    assert "export done" in out
    bundles = sorted(p.name for p in (tmp_path / "panel" / "bundles").iterdir())
    assert bundles == ["blind-sncm-s1", "sncm-s0", "sncm-s1-int8"]  # QUICK: one of each export form
