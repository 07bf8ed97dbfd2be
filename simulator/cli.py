"""``sncm-sim``: collect CIL demonstrations, or show an episode as pictures.

sncm-sim collect --town town01 --weathers 1,3,6,8 --episodes 20 --out data/town01 --workers 2
sncm-sim collect --policy runs/demo/bundle --episodes 20 --seed 20000 --out data/dagger1   # DAgger
sncm-sim show --town town02 --weather 14 --seed 3 --out runs/show --gif
sncm-sim towns
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sncm.cli import ArgumentParser
from sncm.errors import SNCMError
from sncm.simulator.collect import TakeoverConfig
from sncm.simulator.expert import EXPERT_PRESETS, NoiseConfig
from sncm.simulator.kinematics import VEHICLES


def _collect(args: argparse.Namespace) -> int:
    from sncm.simulator.collect import CollectConfig, collect
    from sncm.simulator.weather import parse_weathers

    cfg = CollectConfig(
        town=args.town,
        weathers=tuple(w.id for w in parse_weathers(args.weathers)),
        episodes=args.episodes,
        seed=args.seed,
        n_vehicles=args.vehicles,
        n_pedestrians=args.pedestrians,
        noise=NoiseConfig(rate=args.noise_rate),
        min_route_length=args.min_route_length,
        max_frames=args.max_frames,
        workers=args.workers,
        policy=args.policy,
        takeover=TakeoverConfig(
            deviation=args.takeover_deviation,
            stall_seconds=args.takeover_stall,
            seconds=args.takeover_seconds,
            ttc_seconds=args.takeover_ttc,
            brake_gap=args.takeover_brake,
        ),
        avoid_stopping=not args.no_avoid_stopping,
        expert=args.expert,
        vehicle=args.vehicle,
        dt=args.dt,
        dt_jitter=args.jitter,
    )
    s = collect(cfg, args.out, progress=not args.no_progress)
    driven = ""
    if cfg.policy is not None:
        driven = f"; the policy drove {s.policy_frames} of them ({s.policy_frames / max(s.frames, 1):.0%}), {s.takeovers} take-overs"
    print(
        f"wrote {len(s.files)} files, {s.frames} frames to {args.out}{driven}; goal reached in "
        f"{s.goals_reached}/{s.episodes} episodes; collisions {s.collisions}"
    )
    return 0


def _show(args: argparse.Namespace) -> int:
    from sncm.simulator.routes import episode_routes
    from sncm.simulator.show import drive, save_gif, save_map, save_strip
    from sncm.simulator.simulator import Simulator

    sim = Simulator(args.town, weather=args.weather, vehicle=args.vehicle, dt=args.dt)
    kwargs = {"seed": args.seed, "n_vehicles": args.vehicles, "n_pedestrians": args.pedestrians}
    if args.task:
        ep = episode_routes(sim.town, args.task, 1, seed=args.seed)[0]
        kwargs.update(start=ep.start, goal=ep.goal)
    log = drive(sim, sim.expert(), args.steps, **kwargs)
    out = Path(args.out)
    tag = f"{args.town}_w{args.weather}_s{args.seed}"
    strip = save_strip(log, out / f"{tag}_frames.png", every=args.every)
    made = [strip, save_map(sim.town, sim.world.route, log, out / f"{tag}_map.png")]
    if args.gif:
        made.append(save_gif(log, out / f"{tag}.gif"))
    info = log.infos[-1]
    print(f"{len(log.frames)} steps, goal reached: {info.goal_reached}, collisions {info.collisions}")
    for e in info.junctions:
        print(f"  junction {e.node_name} ({e.kind}): command {e.command.label}, exit {e.exit.value}")
    for p in made:
        print(f"wrote {p}")
    return 0


def _towns(_args: argparse.Namespace) -> int:
    from sncm.simulator.town import available_towns, load_town
    from sncm.simulator.weather import PRESETS

    for name in available_towns():
        t = load_town(name)
        lay = t.layout
        x0, y0, x1, y1 = lay.bounds()
        if getattr(lay, "paths", None):  # a network town: every kind of node it has
            kinds = [lay.node_kind(n) for n in range(len(lay.nodes))]
            counts = ", ".join(f"{kinds.count(k)} {k}" for k in sorted(set(kinds)))
            km = sum(lay.road_length(r) for r in range(len(lay.roads))) / 1000
            print(
                f"{name}: {x1 - x0:.0f} m x {y1 - y0:.0f} m, {len(lay.roads)} roads ({km:.2f} km), {counts}, "
                f"{len(t.spawn_points())} spawn points"
            )
            continue
        kinds = [lay.degree(n) for n in range(len(lay.nodes))]
        print(
            f"{name}: {x1 - x0:.0f} m x {y1 - y0:.0f} m, {len(lay.roads)} roads, {kinds.count(4)} X, "
            f"{kinds.count(3)} T, {kinds.count(2)} corners, {len(t.spawn_points())} spawn points"
        )
    for w in PRESETS.values():
        print(f"weather {w.id:2d}: {w.name} ({w.carla_name}, {w.split})")
    return 0


def _add_vehicle_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--vehicle",
        choices=sorted(VEHICLES),
        default="car",
        help="the ego vehicle (van: 3.3 m wheelbase, 30 deg steering lock)",
    )
    p.add_argument("--dt", type=float, default=0.1, help="[s] control period: 0.1 = 10 Hz, 0.05 = 20 Hz")


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="sncm-sim", description="The embedded driving simulator.")
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help="record expert demonstrations as CIL HDF5 files")
    c.add_argument("--town", default="town01", help="town to record in (sncm-sim towns lists them)")
    c.add_argument("--weathers", default="1,3,6,8", help="CARLA weather ids, comma separated")
    c.add_argument("--episodes", type=int, default=4, help="expert episodes to record (one file each)")
    c.add_argument("--out", required=True, help="folder for data_XXXXX.h5")
    c.add_argument("--workers", type=int, default=1, help="worker processes")
    c.add_argument("--seed", type=int, default=0, help="seed of the routes, traffic and noise")
    c.add_argument(
        "--vehicles", type=int, default=None, help="other cars (none given: CoRL2017's count for the town)"
    )
    c.add_argument(
        "--pedestrians",
        type=int,
        default=None,
        help="pedestrians (none given: CoRL2017's count for the town)",
    )
    c.add_argument(
        "--noise-rate", type=float, default=NoiseConfig().rate, help="steering perturbations per second"
    )
    c.add_argument("--min-route-length", type=float, default=150.0, help="shortest route to record [m]")
    c.add_argument("--max-frames", type=int, default=3000, help="frames per episode at most")
    _add_vehicle_args(c)
    c.add_argument(
        "--jitter",
        type=float,
        default=0.0,
        help="each step lasts dt * (1 + u), |u| <= this (uneven frame intervals)",
    )
    c.add_argument("--no-progress", action="store_true", help="no progress bar")
    d = c.add_argument_group("DAgger (the policy drives, the expert labels every frame)")
    d.add_argument("--policy", type=Path, default=None, help="bundle folder whose policy drives")
    d.add_argument(
        "--takeover-deviation", type=float, default=TakeoverConfig().deviation, help="[m] from the route"
    )
    d.add_argument(
        "--takeover-stall",
        type=float,
        default=TakeoverConfig().stall_seconds,
        help="[s] stopped where the expert goes",
    )
    d.add_argument(
        "--takeover-seconds",
        type=float,
        default=TakeoverConfig().seconds,
        help="[s] the expert drives each time",
    )
    d.add_argument(
        "--takeover-ttc",
        type=float,
        default=None,
        help="[s] also take over when the time to collision with the car or pedestrian ahead falls below this (none given: off)",
    )
    d.add_argument(
        "--takeover-brake",
        type=float,
        default=None,
        help="also take over when the expert brakes at least this much harder than the policy (0-1; none given: off)",
    )
    d.add_argument("--no-avoid-stopping", action="store_true", help="drop CIL's restart rule for the policy")
    c.add_argument(
        "--expert",
        choices=sorted(EXPERT_PRESETS),
        default="default",
        help="the demonstrator (and the DAgger labeller): default is the benchmarks' expert; cautious "
        "brakes earlier for what is ahead (2 m/s^2 planned, not 4) and takes every junction at <= 4.5 m/s",
    )
    c.set_defaults(func=_collect)
    s = sub.add_parser("show", help="drive one expert episode and write pictures of it")
    s.add_argument("--town", default="town01", help="town to drive in")
    s.add_argument("--weather", type=int, default=1, help="CARLA weather id")
    s.add_argument("--seed", type=int, default=0, help="seed of the route and traffic")
    s.add_argument("--steps", type=int, default=400, help="simulation steps to drive")
    s.add_argument(
        "--task",
        choices=["straight", "one_turn", "navigation"],
        default=None,
        help="a CoRL2017 task's kind of route (none given: any route)",
    )
    s.add_argument("--vehicles", type=int, default=0, help="other cars")
    s.add_argument("--pedestrians", type=int, default=0, help="pedestrians")
    _add_vehicle_args(s)
    s.add_argument("--every", type=int, default=10, help="strip: one frame in this many")
    s.add_argument("--gif", action="store_true", help="also write an animated GIF")
    s.add_argument("--out", default="runs/show", help="folder for the strip, map and GIF")
    s.set_defaults(func=_show)
    t = sub.add_parser("towns", help="list the towns and weathers")
    t.set_defaults(func=_towns)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except SNCMError as exc:
        print(f"sncm-sim: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
