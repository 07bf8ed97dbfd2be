"""The drift monitor on healthy closed-loop traffic: false alarms, and how soon it catches a drift.

    .venv/bin/python benchmarks/bench_monitor.py --bundle DIR --out DIR [--episodes 2] [--log traffic.jsonl]

1. Traffic: CoRL2017 episodes (``--episodes`` per task and weather, every condition) driven by the
   bundle through ``sncm-serve`` with ``SNCM_TRAFFIC_LOG`` on, so the log holds exactly what the
   monitor saw: per served frame its time, agent, command, steer, speed and frame digest. ``--log``
   reuses a log instead of driving.
2. Replay: the log through ``SteeringMonitor`` (the service's code, the bundle's priors, window and
   thresholds) under each rule set, evaluated after every ``--stride`` samples of a command once
   its window holds ``min_samples``:
   - ``raw``: every frame, as the monitor worked before issue 13;
   - ``moving only``: frames slower than 0.5 m/s left out;
   - ``filtered``: stationary frames (< 0.5 m/s) and an agent's repeated frames left out, one agent
     at most half a full window (the service's defaults).
   A healthy model's traffic should never flag: each evaluation that does is a false alarm.
3. Detection: the same traffic with one command's steers replaced, in order, by another's (a bundle
   whose ``right`` branch steers like its ``left`` one, and whose ``follow_lane`` branch steers like
   its ``right`` one: "drift"). Delay = that command's samples served (and seconds of its traffic)
   until it flags.

Prints a table; writes ``monitor.json`` (and the traffic log) under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from sncm import machine
from sncm.commands import COMMAND_NAMES
from sncm.manifest import load_bundle_manifest
from sncm.monitor import IntakeRules, read_traffic
from sncm.service.monitor import SteeringMonitor

RULES = {
    "raw": dict(frame_min_speed=0.0, agent_share=1.0, skip_repeats=False),
    "moving only": dict(frame_min_speed=0.5, agent_share=1.0, skip_repeats=False),
    "filtered": {},  # the service's defaults (sncm.monitor.IntakeRules)
}


def drive(bundle: Path, out: Path, episodes: int, workers: int, quick: bool = False) -> Path:
    from sncm.clients.serve import ServeProcess
    from sncm.evaluation.bench import BENCH_SERVE_ARGS, benchmark, served_policy_info
    from sncm.evaluation.protocol import Protocol
    from sncm.evaluation.runner import DriverSpec

    log = out / "traffic.jsonl"
    log.unlink(missing_ok=True)
    env = {"SNCM_TRAFFIC_LOG": str(log), "SNCM_BACKEND": "onnxruntime"}
    with ServeProcess(bundle, log_path=out / "serve.log", extra_args=BENCH_SERVE_ARGS, env=env) as server:
        info = served_policy_info(server.url)
        spec = DriverSpec("http", "monitor-bench", url=server.url)
        proto = (
            Protocol(tasks=("straight",), conditions=("new_weather",), episodes=1)
            if quick
            else Protocol(episodes=episodes)
        )
        benchmark(proto, spec, out / "corl", info=info, workers=workers, restart=True, progress=not quick)
    return log


def read_log(path: Path) -> dict[str, np.ndarray | list]:
    rows = read_traffic(path)
    return {
        "t": np.array([r.time for r in rows]),
        "agents": [r.agent for r in rows],
        "commands": np.array([r.command for r in rows]),
        "steers": np.array([r.steer for r in rows]),
        "speeds": np.array([r.speed for r in rows]),
        "digests": [r.digest for r in rows],
    }


def replay(manifest, traffic: dict, rules: dict, stride: int, watch: int | None = None) -> dict:
    """Feed the traffic in order; per command, evaluations and how many flagged (and when ``watch`` first did)."""
    mon = SteeringMonitor.from_manifest(manifest, intake=IntakeRules(**rules))
    n = len(traffic["steers"])
    evals = np.zeros(4, int)
    alarms = np.zeros(4, int)
    last_eval = np.zeros(4, int)
    first_flag = None
    for i in range(n):
        c = int(traffic["commands"][i])
        mon.observe(
            np.array([c]),
            traffic["steers"][i : i + 1],
            traffic["speeds"][i : i + 1],
            [traffic["agents"][i]],
            [traffic["digests"][i]],
        )
        w = mon.windows[c]
        if w.size >= mon.min_samples and w.served - last_eval[c] >= stride:
            last_eval[c] = w.served
            evals[c] += 1
            if w.drifting():
                alarms[c] += 1
                if watch == c and first_flag is None:
                    first_flag = {"frame": i, "served": w.served, "t": float(traffic["t"][i])}
    return {
        "evaluations": dict(zip(COMMAND_NAMES, evals.tolist(), strict=True)),
        "alarms": dict(zip(COMMAND_NAMES, alarms.tolist(), strict=True)),
        "left_out": dict(mon.skipped),
        "first_flag": first_flag,
    }


def drifted(traffic: dict, bad: int, like: int) -> dict:
    """``bad``'s steers replaced in order by ``like``'s (cycled): a branch that steers like another."""
    out = {k: (v.copy() if isinstance(v, np.ndarray) else list(v)) for k, v in traffic.items()}
    src = traffic["steers"][traffic["commands"] == like]
    idx = np.flatnonzero(traffic["commands"] == bad)
    out["steers"][idx] = src[np.arange(len(idx)) % len(src)]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bundle", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--episodes", type=int, default=2, help="CoRL2017 episodes per task and weather")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--log", type=Path, help="replay this traffic log instead of driving")
    p.add_argument("--quick", action="store_true", help="a smoke run: 1 straight episode in each new weather")
    p.add_argument(
        "--stride", type=int, default=50, help="evaluate a command's window every N of its samples"
    )
    args = p.parse_args(argv)
    print(f"machine: {machine.one_line()}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    log = args.log or drive(args.bundle, args.out, args.episodes, args.workers, args.quick)
    manifest = load_bundle_manifest(args.bundle)
    traffic = read_log(log)
    n = len(traffic["steers"])
    counts = {c: int((traffic["commands"] == i).sum()) for i, c in enumerate(COMMAND_NAMES)}
    print(f"traffic: {n} frames from {len(set(traffic['agents']))} agents; per command {counts}")
    print(
        f"window {manifest.memory_capacity}, min_samples {manifest.drift.min_samples}; stride {args.stride}"
    )
    results = {"frames": n, "per_command": counts, "stride": args.stride, "healthy": {}, "drift": {}}
    drifts = [("right", "left"), ("follow_lane", "right")]
    for name, rules in RULES.items():
        h = replay(manifest, traffic, rules, args.stride)
        results["healthy"][name] = h
        total_e, total_a = sum(h["evaluations"].values()), sum(h["alarms"].values())
        print(f"\n[{name}] {rules}")
        print(f"  left out: {h['left_out']}")
        print("  healthy traffic: alarms / evaluations per command")
        for c in COMMAND_NAMES:
            e, a = h["evaluations"][c], h["alarms"][c]
            print(
                f"    {c:>12}: {a:>5} / {e:<5} ({100 * a / e:.1f} %)" if e else f"    {c:>12}: no full window"
            )
        print(
            f"    {'all':>12}: {total_a} / {total_e}"
            + (f" ({100 * total_a / total_e:.2f} %)" if total_e else "")
        )
        for bad_name, like_name in drifts:
            bad_c, like_c = COMMAND_NAMES.index(bad_name), COMMAND_NAMES.index(like_name)
            if not (traffic["commands"] == like_c).any() or not (traffic["commands"] == bad_c).any():
                print(
                    f"  drift ({bad_name} steers like {like_name}): not simulated (no {like_name} or {bad_name} traffic)"
                )
                continue
            d = replay(manifest, drifted(traffic, bad_c, like_c), rules, args.stride, watch=bad_c)
            results["drift"].setdefault(name, {})[f"{bad_name} like {like_name}"] = d
            ff = d["first_flag"]
            what = f"  drift ({bad_name} steers like {like_name})"
            if ff is None:
                print(f"{what}: never flagged ({d['evaluations'][bad_name]} evaluations)")
                continue
            t_bad = traffic["t"][traffic["commands"] == bad_c]
            secs = float(np.clip(ff["t"] - t_bad[0], 0, None)) if len(t_bad) else float("nan")
            print(
                f"{what}: flagged after {ff['served']} {bad_name} samples in the window's stream "
                f"({secs:.0f} s of traffic after its first frame); "
                f"{d['alarms'][bad_name]}/{d['evaluations'][bad_name]} of its evaluations flag"
            )
    (args.out / "monitor.json").write_text(json.dumps({"machine": machine.describe(), **results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
