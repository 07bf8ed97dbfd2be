"""Run inside a loopback-only network namespace by tests/evaluation/test_ray.py (not collected):
a real two-node Ray cluster (``ray.cluster_utils.Cluster``: a head and a worker node, one CPU each)
drives a reduced CoRL2017 evaluation with the expert; the worker node is killed mid-run. Prints one
JSON line with what the test checks."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import ray
from ray.cluster_utils import Cluster

from sncm.evaluation.protocol import Protocol, build_episodes
from sncm.evaluation.ray_runner import RayOptions
from sncm.evaluation.runner import DriverSpec, run_episodes

out = Path(sys.argv[1])
specs = build_episodes(Protocol(tasks=("straight", "one_turn"), conditions=("training",), episodes=2, seed=5))
expert = DriverSpec("expert", "expert")
node_ip = "127.0.0.1"
cluster = Cluster(
    initialize_head=True,
    head_node_args={"num_cpus": 1, "include_dashboard": False, "node_ip_address": node_ip},
)
worker = cluster.add_node(num_cpus=1, node_ip_address=node_ip)
cluster.wait_for_nodes()
ray.init(address=cluster.address, log_to_driver=False)
results = out / "ray.jsonl"
killed = {}


def kill_worker_once_a_record_is_in() -> None:
    deadline = time.time() + 600
    while time.time() < deadline:
        if results.exists() and results.read_text().count("\n") >= 1:
            cluster.remove_node(worker, allow_graceful=False)
            killed["after"] = results.read_text().count("\n")
            return
        time.sleep(0.2)


threading.Thread(target=kill_worker_once_a_record_is_in, daemon=True).start()
rows, stats = run_episodes(
    specs,
    expert,
    policy="expert",
    results_path=results,
    workers=RayOptions(address=cluster.address),
    progress=False,
)
failing = specs[0].id


def flaky(spec, driver, scene, *, nocrash=False):
    """An episode function that raises for one episode (a bug in a task)."""
    if spec.id == failing:
        raise RuntimeError("a bug in the task")
    return run_episode(spec, driver, scene, nocrash=nocrash)


from sncm.evaluation.harness import run_episode  # noqa: E402
from sncm.evaluation.ray_runner import EpisodeTaskError  # noqa: E402

two = specs[:2]
kept, _ = run_episodes(
    two, expert, policy="expert", results_path=out / "continue.jsonl", progress=False, episode_fn=flaky,
    workers=RayOptions(address=cluster.address, on_error="continue"),
)  # fmt: skip
stopped = None
try:
    run_episodes(
        two, expert, policy="expert", results_path=out / "stop.jsonl", progress=False, episode_fn=flaky,
        workers=RayOptions(address=cluster.address),
    )  # fmt: skip
except EpisodeTaskError as exc:
    stopped = str(exc)
# an experiment on the same cluster (one cluster for every Ray check): its stages as Ray tasks, the
# code of each fixed by the run's wheel, not by this checkout
# (its own driver process, as a user's `sncm experiment run --ray ADDRESS` is)
tiny = Path(__file__).resolve().parents[1] / "workflows" / "tiny_experiment.toml"
exp_root = out / "experiment"
cli = [sys.executable, "-m", "sncm.workflows.cli", "experiment", "run", str(tiny), "--out", str(exp_root)]
exp_run = subprocess.run([*cli, "--ray", cluster.address], capture_output=True, text=True, timeout=600)
if exp_run.returncode != 0:
    sys.exit(f"the experiment on Ray failed: {exp_run.stderr[-2000:]}")
exp_done = {p.parent.name.rsplit("-", 1)[0]: json.loads(p.read_text()) for p in exp_root.glob("*/done.json")}
# the commit the stage's own records name (the wheel has no git: the job hands the driver's over)
exp_commit = json.loads(next(exp_root.glob("corl-*/results.json")).read_text())["provenance"]["commit"]
checkout = str(Path(__file__).resolve().parents[2])
listening = subprocess.run(["ss", "-Htan"], capture_output=True, text=True).stdout.split("\n")
ray.shutdown()
cluster.shutdown()
local, _ = run_episodes(
    specs, expert, policy="expert", results_path=out / "local.jsonl", workers=1, progress=False
)
ids = [json.loads(line)["id"] for line in results.read_text().splitlines()]


def strip(r: dict) -> dict:
    return {k: v for k, v in r.items() if k != "wall_s"}


addresses = sorted(
    {part.rsplit(":", 1)[0] for line in listening if line.strip() for part in line.split()[3:5]}
)
print(
    json.dumps(
        {
            "episodes": len(specs),
            "ids": ids,
            "unique": len(set(ids)),
            "killed_after": killed.get("after"),
            "same_as_local": [strip(a) for a in rows] == [strip(b) for b in local],
            "addresses": addresses,
            "failing": failing,
            "continue_ids": [
                json.loads(line)["id"] for line in (out / "continue.jsonl").read_text().splitlines()
            ],
            "stopped": stopped,
            "experiment_stages": sorted(exp_done),
            "experiment_code": sorted({d["code"] for d in exp_done.values()}),
            "checkout": checkout,
            "experiment_commit": exp_commit,
        }
    )
)
