"""benchmarks/freeze.sh: a frozen install of one commit for long background jobs."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from tests.benchmarks.conftest import ROOT


def test_freeze_installs_the_commit_and_its_records_name_it(run_script, bench, tmp_path) -> None:
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode != 0:
        pytest.fail("the suite runs from a git checkout (freeze.sh installs one of its commits)")
    sha = head.stdout.strip()
    dest = tmp_path / "frozen"
    out = run_script(["bash", str(bench / "freeze.sh"), "HEAD", str(dest)], timeout=300)
    assert f"frozen {sha[:12]}" in out
    assert (dest / "COMMIT").read_text().strip() == sha and (dest / "bin" / "sncm-bench").exists()
    assert (dest / "study_converged.sh").exists() and (dest / "nocrash_recipe.sh").exists()
    probe = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sncm, sncm.provenance as p; print(sncm.__file__); print(p.source_commit())",
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "PYTHONSAFEPATH": "1", "PYTHONPATH": str(dest)},
    )
    assert probe.returncode == 0, probe.stderr
    where, commit = probe.stdout.splitlines()
    assert where.startswith(str(dest)), where  # the frozen copy, not the work tree's editable install
    assert commit == repr((sha, False))
    again = subprocess.run(
        ["bash", str(bench / "freeze.sh"), "HEAD", str(dest)], capture_output=True, text=True
    )
    assert again.returncode == 2 and "exists" in again.stderr  # never updated in place
