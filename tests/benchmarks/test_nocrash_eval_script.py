"""benchmarks/nocrash_eval.sh, QUICK."""

from __future__ import annotations

import re

import pytest


@pytest.mark.slow
def test_nocrash_eval_script_runs_quick(run_script, bench, tmp_path, tiny_bundle) -> None:
    env = {"QUICK": "1", "BUNDLE": str(tiny_bundle), "OUT": str(tmp_path / "eval")}
    out = run_script(["bash", str(bench / "nocrash_eval.sh")], timeout=400, env=env)
    assert re.search(r"=== \S+ done", out), out[-2000:]
    for sub in ("corl_t4", "nocrash"):
        assert (tmp_path / "eval" / sub / "episodes.jsonl").exists()
    assert '"backend": "onnxruntime"' in (tmp_path / "eval" / "nocrash" / "results.json").read_text()
