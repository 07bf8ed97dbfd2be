"""The expert in the network towns (curves01, curves02): every route of their route sets without
traffic, NoCrash-regular with traffic, and the van at 20 Hz.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_network_expert.py --out benchmarks/results/network_expert

Part A drives every CoRL2017 route (25 each of straight, one_turn, navigation, seed 0: the
protocol's pairs) and every NoCrash route (25 test, 25 validation) without traffic, with the
CoRL2017 time budget (NoCrash's time-out for its routes). Part B is NoCrash's regular task: the 25
test routes x ``--repetitions`` traffic seeds with ``nocrash_traffic(town, "regular")`` (Town01's
reference density per km of road), NoCrash's time-out, and *any* collision a failure (stricter than
NoCrash's intensity thresholds). Part C drives the 25 navigation routes with the van at 20 Hz
(``dt`` 0.05 s, jitter 0.2) without traffic. Part D is NoCrash's dense task, one traffic seed per
test route. No frames are rendered (the expert does not look).
Records: ``episodes.jsonl.gz`` (one line per episode), ``summary.json`` and ``README.md`` with the
command, the commit and the CPU.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import platform
import subprocess
import sys
import time
import zlib
from pathlib import Path

from sncm import machine
from sncm.evaluation.nocrash import nocrash_routes, nocrash_traffic, time_out_s
from sncm.simulator.routes import episode_routes, time_budget
from sncm.simulator.simulator import Simulator
from sncm.simulator.world import WorldConfig


def _cpu() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        return next(
            line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name")
        )
    except (OSError, subprocess.CalledProcessError, StopIteration):
        return platform.processor() or "unknown"


def _commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def drive(sim: Simulator, ep, seed: int, budget: float, cars: int = 0, peds: int = 0) -> dict:
    obs = sim.reset(seed=seed, start=ep.start, goal=ep.goal, n_vehicles=cars, n_pedestrians=peds)
    expert = sim.expert()
    while not obs.info.goal_reached and obs.info.time < budget and not obs.info.collided:
        obs = sim.step(expert(obs))
    info = obs.info
    events = [e for e in info.junctions if e.mismatch is not None]
    return {
        "goal_reached": bool(info.goal_reached),
        "success": bool(info.goal_reached and not any(info.collisions.values())),
        "time_s": round(info.time, 2),
        "budget_s": round(budget, 2),
        "route_m": round(ep.length, 1),
        "collisions": dict(info.collisions),
        "infractions": dict(info.infractions),
        "junctions": len(info.junctions),
        "commanded_junctions": len(events),
        "mismatches": sum(bool(e.mismatch) for e in events),
        "kinds": sorted({e.kind for e in info.junctions}),
    }


LIMIT: list[int | None] = [None]  # --limit: routes per set (a smoke run); None = every route


def _take(routes: list) -> list:
    return routes[: LIMIT[0]] if LIMIT[0] is not None else routes


def part_a(town: str, sim: Simulator) -> list[dict]:
    out = []
    for task in ("straight", "one_turn", "navigation"):
        for i, ep in enumerate(_take(episode_routes(town, task, 25, seed=0))):
            out.append(
                {
                    "part": "A",
                    "town": town,
                    "set": f"corl/{task}",
                    "index": i,
                    **drive(sim, ep, i, time_budget(ep.length)),
                }
            )
    for split in ("test", "validation"):
        for i, ep in enumerate(_take(nocrash_routes(town, split))):
            out.append(
                {
                    "part": "A",
                    "town": town,
                    "set": f"nocrash/{split}",
                    "index": i,
                    **drive(sim, ep, i, time_out_s(ep.length)),
                }
            )
    return out


def part_b(town: str, sim: Simulator, repetitions: int) -> list[dict]:
    cars, peds = nocrash_traffic(town, "regular")
    out = []
    for rep in range(repetitions):
        for i, ep in enumerate(_take(nocrash_routes(town, "test"))):
            seed = zlib.crc32(f"network_expert/{town}/{i}/{rep}".encode()) % (2**31)
            rec = drive(sim, ep, seed, time_out_s(ep.length), cars, peds)
            out.append(
                {
                    "part": "B",
                    "town": town,
                    "set": "nocrash/test/regular",
                    "index": i,
                    "repetition": rep,
                    "traffic": [cars, peds],
                    **rec,
                }
            )
    return out


def part_d(town: str, sim: Simulator) -> list[dict]:
    """NoCrash's dense task, one traffic seed per route (beyond what the issue asks: how far it holds)."""
    cars, peds = nocrash_traffic(town, "dense")
    out = []
    for i, ep in enumerate(_take(nocrash_routes(town, "test"))):
        seed = zlib.crc32(f"network_expert/{town}/{i}/dense".encode()) % (2**31)
        rec = drive(sim, ep, seed, time_out_s(ep.length), cars, peds)
        out.append(
            {
                "part": "D",
                "town": town,
                "set": "nocrash/test/dense",
                "index": i,
                "traffic": [cars, peds],
                **rec,
            }
        )
    return out


def part_c(town: str) -> list[dict]:
    sim = Simulator(town, render=False, world=WorldConfig(vehicle="van", dt=0.05, dt_jitter=0.2))
    return [
        {
            "part": "C",
            "town": town,
            "set": "corl/navigation/van_20hz",
            "index": i,
            **drive(sim, ep, i, time_budget(ep.length)),
        }
        for i, ep in enumerate(_take(episode_routes(town, "navigation", 25, seed=0)))
    ]


def summarise(records: list[dict]) -> dict:
    groups: dict[str, list[dict]] = {}
    for r in records:
        groups.setdefault(
            f"{r['town']} {r['part']} {r['set'].split('/')[0] if r['part'] == 'A' else r['set']}", []
        ).append(r)
    out = {}
    for key, rs in sorted(groups.items()):
        out[key] = {
            "episodes": len(rs),
            "success": sum(r["success"] for r in rs),
            "collisions": sum(sum(r["collisions"].values()) > 0 for r in rs),
            "off_road_or_opposite": sum(
                r["infractions"]["off_road"] + r["infractions"]["opposite_lane"] for r in rs
            ),
            "mismatches": sum(r["mismatches"] for r in rs),
            "commanded_junctions": sum(r["commanded_junctions"] for r in rs),
            "km": round(sum(r["route_m"] for r in rs if r["success"]) / 1000, 2),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--towns", default="curves01,curves02")
    p.add_argument("--repetitions", type=int, default=3)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/network_expert"))
    p.add_argument(
        "--limit", type=int, default=None, help="routes per set (a smoke run; default every route)"
    )
    args = p.parse_args(argv)
    LIMIT[0] = args.limit
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"machine: {machine.one_line()}", flush=True)
    t0 = time.time()
    records: list[dict] = []
    for town in args.towns.split(","):
        sim = Simulator(town, render=False)
        records += part_a(town, sim) + part_b(town, sim, args.repetitions) + part_c(town) + part_d(town, sim)
        print(f"{town} done after {time.time() - t0:.0f} s", flush=True)
    with gzip.open(args.out / "episodes.jsonl.gz", "wt") as f:
        for r in records:
            f.write(json.dumps(r, sort_keys=True) + "\n")
    summary = {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "commit": _commit(),
        "cpu": _cpu(),
        "machine": machine.one_line(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "wall_s": round(time.time() - t0, 1),
        "groups": summarise(records),
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
