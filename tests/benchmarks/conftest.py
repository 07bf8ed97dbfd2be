"""Smoke runs of every script under benchmarks/ with its quickest options: a refactor that breaks one
fails here. The figures they print are not checked; that they finish, and print what they exist to print,
is. One module per shell script: each takes minutes, and ``make test`` (xdist ``--dist loadfile``) can
only spread modules over its workers."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def bench() -> Path:
    return ROOT / "benchmarks"


@pytest.fixture
def run_script():
    """Run a command from the checkout with one intra-op thread; assert exit 0; return its output."""

    def run(cmd: list[str], timeout: float, env: dict | None = None) -> str:
        proc = subprocess.run(
            cmd,
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=timeout,
            env={**os.environ, "OMP_NUM_THREADS": "1", "PY": sys.executable, **(env or {})},
        )
        out = proc.stdout + proc.stderr
        assert proc.returncode == 0, f"{' '.join(map(str, cmd[:3]))} exited {proc.returncode}:\n{out[-3000:]}"
        return out

    return run
