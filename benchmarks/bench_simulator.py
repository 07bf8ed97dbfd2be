"""Simulator throughput and the expert's route completion.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_simulator.py            # full (~2-4 min)
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_simulator.py --quick    # ~30 s

Prints, per town and traffic setting, steps per second of the whole loop (world step + expert +
camera frame) with rendering and without, on one core, and the share of each; then the expert's
route completion over N CoRL-style navigation routes per town, without and with CoRL2017's
traffic (20 cars / 50 pedestrians in town01, 15 / 50 in town02). The machine's load average is
printed beside the figures: on a shared machine they are lower bounds.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from sncm import machine
from sncm.simulator.collect import DEFAULT_TRAFFIC  # noqa: E402
from sncm.simulator.expert import Expert  # noqa: E402
from sncm.simulator.renderer import Renderer  # noqa: E402
from sncm.simulator.routes import episode_routes, time_budget  # noqa: E402
from sncm.simulator.world import World  # noqa: E402


def throughput(town: str, traffic: tuple[int, int], weather: int, steps: int, seed: int = 0) -> dict:
    """Steps/s of expert driving with and without frames, timed per part in wall-clock and in this
    process's CPU time (the second is what one core gives when others share the machine)."""
    world = World(town)
    renderer = Renderer(world.town, weather=weather)
    wall = np.zeros(3)  # expert, world, render
    cpu = np.zeros(3)
    done, episode = 0, 0
    clock = (time.perf_counter, time.process_time)
    while done < steps:
        world.reset(seed=seed + episode, n_vehicles=traffic[0], n_pedestrians=traffic[1])
        expert = Expert(world)
        episode += 1
        renderer.render(world)
        while done < steps:
            marks = [(clock[0](), clock[1]())]
            control = expert()
            marks.append((clock[0](), clock[1]()))
            info = world.step(control)
            marks.append((clock[0](), clock[1]()))
            renderer.render(world)
            marks.append((clock[0](), clock[1]()))
            m = np.array(marks)
            wall += np.diff(m[:, 0])
            cpu += np.diff(m[:, 1])
            done += 1
            if info.goal_reached or info.collided:
                break
    return {
        "wall": steps / wall.sum(),
        "wall_core": steps / wall[:2].sum(),
        "cpu": steps / cpu.sum(),
        "cpu_core": steps / cpu[:2].sum(),
        "ms": 1e3 * cpu / steps,
    }


def completion(town: str, traffic: tuple[int, int], n: int, seed: int) -> dict:
    """The expert on ``n`` navigation routes (no frames): goal reached, collisions, infractions."""
    world = World(town)
    goals = clean = hits = off = opp = mismatches = junctions = 0
    km = 0.0
    for k, ep in enumerate(episode_routes(town, "navigation", n, seed=seed)):
        world.reset(
            seed=seed + k, start=ep.start, goal=ep.goal, n_vehicles=traffic[0], n_pedestrians=traffic[1]
        )
        expert = Expert(world)
        info = world.info()
        for _ in range(int(time_budget(ep.length) / world.cfg.dt)):
            info = world.step(expert())
            if info.goal_reached:
                break
        n_hits = sum(info.collisions.values())
        goals += info.goal_reached
        clean += info.goal_reached and n_hits == 0
        hits += n_hits
        off += info.infractions["off_road"]
        opp += info.infractions["opposite_lane"]
        judged = [e for e in info.junctions if e.mismatch is not None]
        junctions += len(judged)
        mismatches += sum(e.mismatch for e in judged)
        km += info.distance_travelled / 1000
    return {
        "routes": n,
        "goal": goals,
        "goal_without_collision": clean,
        "collisions": hits,
        "off_road": off,
        "opposite_lane": opp,
        "junctions": junctions,
        "mismatches": mismatches,
        "km": km,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=3000, help="timed steps per setting")
    p.add_argument("--routes", type=int, default=25, help="navigation routes per town and traffic setting")
    p.add_argument("--quick", action="store_true", help="600 steps, 5 routes")
    p.add_argument(
        "--towns", default="town01,town02", help="comma separated (curves01,curves02: the network towns)"
    )
    args = p.parse_args()
    towns = args.towns.split(",")
    print(f"machine: {machine.one_line()}", flush=True)
    steps, routes = (600, 5) if args.quick else (args.steps, args.routes)
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (numpy on one thread)")
    print(
        f"\nthroughput, expert driving, {steps} steps per row: steps/s by CPU time of this process "
        "(wall clock in brackets); CPU ms per step by part"
    )
    print(
        f"{'town':8} {'traffic':>8} {'weather':>7} {'with frames':>17} {'without frames':>17} {'frame':>7} "
        f"{'world':>7} {'expert':>7}"
    )
    for town in towns:
        for traffic in ((0, 0), DEFAULT_TRAFFIC[town]):
            for weather in (1, 6):
                r = throughput(town, traffic, weather, steps)
                ms = r["ms"]
                print(
                    f"{town:8} {traffic[0]:>3}/{traffic[1]:<4} {weather:>7} {r['cpu']:>7.0f} ({r['wall']:>6.0f}) "
                    f"{r['cpu_core']:>8.0f} ({r['wall_core']:>6.0f}) {ms[2]:>7.3f} {ms[1]:>7.3f} {ms[0]:>7.3f}"
                )
    print(f"\nexpert route completion, {routes} navigation routes per row (clear weather, no frames)")
    for town in towns:
        for traffic in ((0, 0), DEFAULT_TRAFFIC[town]):
            c = completion(town, traffic, routes, seed=1000)
            rate = c["goal_without_collision"] / c["routes"]
            print(
                f"{town} traffic {traffic[0]}/{traffic[1]}: goal {c['goal']}/{c['routes']}, without collision "
                f"{c['goal_without_collision']}/{c['routes']} ({100 * rate:.0f}%), collisions {c['collisions']}, "
                f"off-road {c['off_road']}, opposite lane {c['opposite_lane']}, command mismatches "
                f"{c['mismatches']}/{c['junctions']} junctions, {c['km']:.1f} km"
            )
    print(f"\nload average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
