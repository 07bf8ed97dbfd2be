"""Evaluations on Ray: a real two-node cluster inside a loopback-only network namespace (``unshare
-n``, only ``lo`` up: on these machines Ray's address detection must not see another interface)
drives a reduced evaluation; the worker node is killed mid-run and every episode still comes back
exactly once, equal to a local run of the same episodes (the simulator is deterministic); a task
that raises is reported or skipped as the flag says; an experiment's stages run on the same cluster
(one cluster for every Ray check) with the code of the run's wheel; and nothing of the cluster talks
to an address but loopback."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="the ray extra (make install brings it)")
SCRIPT = Path(__file__).with_name("ray_cluster_check.py")


def _namespace_works() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    return subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode == 0


@pytest.mark.slow
@pytest.mark.skipif(not _namespace_works(), reason="needs unshare -n (root or user namespaces) and ip")
def test_a_worker_node_killed_mid_run_loses_and_duplicates_no_episode(tmp_path):
    cmd = f"ip link set lo up && exec {sys.executable} {SCRIPT} {tmp_path}"
    r = subprocess.run(["unshare", "-n", "sh", "-c", cmd], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["killed_after"] is not None and got["killed_after"] < got["episodes"]  # killed mid-run
    assert len(got["ids"]) == got["unique"] == got["episodes"]  # every episode once
    assert got["same_as_local"]
    # a task that raises: reported with its episode id; the run goes on or stops as the flag says
    assert got["failing"] not in got["continue_ids"]
    assert len(got["continue_ids"]) == 1 and got["stopped"] and got["failing"] in got["stopped"]
    # an experiment's stages on the same cluster, their code the run's wheel (not this checkout)
    assert got["experiment_stages"] == ["corl", "demonstrations", "more"]
    assert got["experiment_code"] and not any(c.startswith(got["checkout"]) for c in got["experiment_code"])
    head = subprocess.run(["git", "-C", got["checkout"], "rev-parse", "HEAD"], capture_output=True, text=True)
    assert got["experiment_commit"] == head.stdout.strip()  # its records name the commit of the wheel
    assert set(got["addresses"]) <= {"127.0.0.1", "[::ffff:127.0.0.1]", "*", "0.0.0.0", "[::]", "[::1]"}, got[
        "addresses"
    ]
