"""Why NoCrash recipe version 1's policy collides on the validation routes: re-drive the first N
weather-1 episodes of this folder's records that ended in a collision, with the bundle in process
(onnxruntime), and print the last 3 s before the impact: ego speed, the policy's throttle and brake
(post-processed as sncm-bench does), the expert's throttle and brake on the same state, the expert's
free gap ahead, whether the world lets the ego into the next junction, the junction it is in, and the
speed head's prediction. Output: collision_traces.txt.

    python benchmarks/results/nocrash/policy/validation/trace_collisions.py 6
    # another version's bundle and records, one task:
    python benchmarks/results/nocrash/policy/validation/trace_collisions.py 8 \
        --bundle benchmarks/results/nocrash/policy_v2/bundle \
        --records benchmarks/results/nocrash/policy_v2/validation --task dense
"""

import argparse
import gzip
import json
import math
from pathlib import Path

import numpy as np

from sncm.evaluation.harness import Scene, collision_impact
from sncm.evaluation.nocrash import COLLISION_THRESHOLDS, NoCrashProtocol, build_episodes
from sncm.simulator.collect import PolicyDriver

HERE = Path(__file__).parent
BUNDLE = HERE.parent / "bundle"


def records(folder: Path = HERE) -> list[dict]:
    packed = folder / "episodes.jsonl.gz"
    with gzip.open(packed, "rt") if packed.exists() else open(folder / "episodes.jsonl") as f:
        return [json.loads(line) for line in f]


def trace(spec, scene: Scene, driver: PolicyDriver) -> None:
    sim = scene.simulator(spec.town)
    obs = sim.reset(
        seed=spec.seed,
        start=spec.start,
        goal=spec.goal,
        n_vehicles=spec.n_vehicles,
        n_pedestrians=spec.n_pedestrians,
        weather=spec.weather,
    )
    expert, world, history = sim.expert(), sim.world, []
    for _ in range(int(spec.time_budget_s / world.cfg.dt)):
        obs = obs._replace(frame=sim.render())
        before, control, wanted = obs, driver(obs), expert(obs)
        junction = int(world.town.roadmap.junction_at(world.ego.x, world.ego.y))
        history.append(
            (
                round(obs.speed, 2),
                round(control.throttle, 2),
                round(control.brake, 2),
                round(wanted.throttle, 2),
                round(wanted.brake, 2),
                round(min(expert.gap_ahead(), 99), 1),
                world.may_enter_next_junction(),
                junction,
                round(driver.predicted_speed or -1, 2),
            )
        )
        obs = sim.step(control)
        if obs.info.collided and collision_impact(before, obs, COLLISION_THRESHOLDS):
            break
    else:
        print(spec.id, "no collision this time")
        return
    cars, ego = world.traffic, world.ego
    if cars.n:
        dist = np.hypot(cars.x - ego.x, cars.y - ego.y)
        k = int(np.argmin(dist))
        heading = (math.degrees(cars.h[k] - ego.heading) + 180) % 360 - 180
        bearing = (
            math.degrees(math.atan2(cars.y[k] - ego.y, cars.x[k] - ego.x) - ego.heading) + 180
        ) % 360 - 180
        near = f"v_other {float(cars.v[k]):.1f} nearest car d={dist[k]:.1f} heading_rel={heading:.0f} bearing={bearing:.0f}"
    else:
        near = "no traffic car"
    print(spec.id, near, "cmd", obs.command)
    print("  last 3 s (speed, thr, brk | expert thr, brk, gap, may_enter, junction, predspeed):")
    for row in history[-30::3]:
        print("   ", row)


def main(n: int, bundle: Path, folder: Path, tasks: tuple[str, ...]) -> None:
    failed = [
        r["id"]
        for r in records(folder)
        if r["ended"] == "collision" and r["weather"] == 1 and r["task"] in tasks
    ][:n]
    protocol = NoCrashProtocol(
        split="validation", repetitions=1, conditions=("training",), tasks=("regular", "dense")
    )
    specs = {s.id: s for s in build_episodes(protocol)}
    scene, driver = Scene(), PolicyDriver(bundle)
    for episode in failed:
        trace(specs[episode], scene, driver)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n", nargs="?", type=int, default=6, help="collision episodes to re-drive")
    ap.add_argument("--bundle", type=Path, default=BUNDLE)
    ap.add_argument("--records", type=Path, default=HERE, help="folder with episodes.jsonl(.gz)")
    ap.add_argument("--task", choices=("regular", "dense"), action="append")
    a = ap.parse_args()
    main(a.n, a.bundle, a.records, tuple(a.task or ("regular", "dense")))
