"""Episodes/s of a reduced NoCrash protocol (the expert, regular traffic) through Ray against local
worker processes, in one run, interleaved rounds, medians:

- Ray with 2 CPUs (one node) against ``--workers 2`` (target >= 0.9x);
- 2 worker nodes of 1 CPU each against one such node (target >= 1.7x).

Cluster start-up is not timed (it happens once per configuration), and each Ray worker is warmed by
one episode per CPU first; ``--workers 2`` starts its two processes inside the timed run, as every
``sncm-bench --workers`` run does. Each round drives the same episodes from an empty results file. On these machines Ray must not see a network interface: the
script re-runs itself inside ``unshare -n`` with only ``lo`` up when it is not in such a namespace.

    python benchmarks/bench_ray.py [--routes 6] [--rounds 3] [--out benchmarks/results/ray]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sncm import machine

CONFIGS = ("workers2", "ray_2cpu", "ray_1node", "ray_2nodes")


def only_loopback() -> bool:
    links = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout.splitlines()
    return len(links) == 1 and ": lo:" in links[0]


def episodes(routes: int):
    from sncm.evaluation.nocrash import NoCrashProtocol, build_episodes

    proto = NoCrashProtocol(
        tasks=("regular",), conditions=("training",), routes=routes, repetitions=1, weathers=(1,)
    )
    return build_episodes(proto)


def drive(specs, workers) -> float:
    """Episodes/s of one run of ``specs`` from an empty results file."""
    from sncm.evaluation.nocrash import nocrash_episode
    from sncm.evaluation.runner import DriverSpec, run_episodes

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        rows, _ = run_episodes(
            specs, DriverSpec("expert", "expert"), policy="expert", results_path=Path(d) / "r.jsonl",
            workers=workers, progress=False, episode_fn=nocrash_episode,
        )  # fmt: skip
        return len(rows) / (time.perf_counter() - t0)


class RayConfig:
    """A cluster of ``nodes`` worker nodes of ``cpus`` each (the head schedules only)."""

    def __init__(self, nodes: int, cpus: int) -> None:
        import ray
        from ray.cluster_utils import Cluster

        ip = "127.0.0.1"
        self.cluster = Cluster(
            initialize_head=True,
            head_node_args={"num_cpus": 0, "include_dashboard": False, "node_ip_address": ip},
        )
        for _ in range(nodes):
            self.cluster.add_node(num_cpus=cpus, node_ip_address=ip)
        self.cluster.wait_for_nodes()
        ray.init(address=self.cluster.address, log_to_driver=False)

    def close(self) -> None:
        import ray

        ray.shutdown()
        self.cluster.shutdown()


def measure(routes: int, rounds: int, configs: tuple[str, ...]) -> dict[str, list[float]]:
    from sncm.evaluation.ray_runner import RayOptions

    specs = episodes(routes)
    shape = {"ray_2cpu": (1, 2), "ray_1node": (1, 1), "ray_2nodes": (2, 1)}
    out: dict[str, list[float]] = {c: [] for c in configs}
    for r in range(rounds):
        for c in configs:
            if c == "workers2":
                out[c].append(drive(specs, 2))
            else:
                cfg = RayConfig(*shape[c])
                try:
                    nodes, cpus = shape[c]  # every worker warm (imports, towns): one episode per CPU first
                    drive(specs[: nodes * cpus], RayOptions(address=cfg.cluster.address))
                    out[c].append(drive(specs, RayOptions(address=cfg.cluster.address)))
                finally:
                    cfg.close()
            print(f"round {r + 1} {c}: {out[c][-1]:.3f} episodes/s", flush=True)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--routes", type=int, default=6, help="NoCrash routes (regular, training town, weather 1)")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--configs", default=",".join(CONFIGS), help=f"comma list of {', '.join(CONFIGS)}")
    p.add_argument("--out", type=Path, default=None, help="write ray.json and ray.md here")
    args = p.parse_args()
    if not only_loopback():
        if shutil.which("unshare") is None:
            print("bench_ray: needs unshare -n (Ray must see loopback only here)", file=sys.stderr)
            return 2
        inner = f"ip link set lo up && exec {sys.executable} {' '.join(map(str, sys.argv))}"
        return subprocess.run(["unshare", "-n", "sh", "-c", inner], env=os.environ).returncode
    configs = tuple(c for c in args.configs.split(",") if c)
    got = measure(args.routes, args.rounds, configs)
    med = {c: statistics.median(v) for c, v in got.items()}
    lines = [
        f"machine: {machine.one_line()}",
        f"{args.routes} episodes, {args.rounds} interleaved rounds, medians",
        "",
    ]
    lines += [f"| {c} | {med[c]:.3f} episodes/s |" for c in configs]
    ratios = {}
    if {"workers2", "ray_2cpu"} <= set(med):
        ratios["ray_2cpu / workers2"] = med["ray_2cpu"] / med["workers2"]
    if {"ray_1node", "ray_2nodes"} <= set(med):
        ratios["ray_2nodes / ray_1node"] = med["ray_2nodes"] / med["ray_1node"]
    lines += ["", *(f"{k}: {v:.2f}x" for k, v in ratios.items())]
    print("\n".join(lines))
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        doc = {
            "machine": machine.describe(),
            "routes": args.routes,
            "rounds": got,
            "medians": med,
            "ratios": ratios,
        }
        (args.out / "ray.json").write_text(json.dumps(doc, indent=1))
        (args.out / "ray.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
