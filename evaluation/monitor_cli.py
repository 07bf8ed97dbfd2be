"""``sncm-bench monitor``: the monitor's evaluation on real traffic.

    sncm-bench monitor run --panel-dir runs/panel --out benchmarks/results/monitor_eval [--only a,b]
    sncm-bench monitor report --out benchmarks/results/monitor_eval
    sncm-bench monitor pack --out runs/monitor_eval --panel-dir runs/panel --dest DIR [--demonstrations D]

``run`` drives every panel entry whose bundle exists (``sncm.evaluation.monitor_drive``; resumable:
finished entries are kept); ``pack`` copies the finished entries' records (the traffic log compacted)
and the demonstrations' targets into a folder to commit, which ``report`` reads without the panel's
bundles (``--out DIR --panel-dir DIR --demonstrations DIR/demonstrations.npz``); ``report`` replays the recorded traffic through the service's own
monitor code and writes the records, the tables and the PNGs (``sncm.evaluation.monitor_report``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sncm.errors import SNCMError
from sncm.evaluation.monitor_panel import PANEL, entry, load_panel


def _run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sncm-bench monitor run", description="Drive the monitor evaluation's panel."
    )
    p.add_argument(
        "--panel-dir", type=Path, required=True, help="what benchmarks/monitor_panel.sh made (bundles/)"
    )
    p.add_argument("--out", type=Path, required=True, help="results folder (cells/<entry>/...)")
    p.add_argument(
        "--only", default=None, help="comma list of entry names (default: every entry with a bundle)"
    )
    p.add_argument("--workers", type=int, default=2, help="simulator worker processes (default 2)")
    p.add_argument(
        "--hours-s",
        type=float,
        default=1800.0,
        help="CoRL2017 episodes for the hours entries, per condition, until their time budgets sum to this "
        "many seconds (default 1800; episodes end at the goal, so less is driven)",
    )
    p.add_argument(
        "--corl-episodes", type=int, default=1, help="navigation_dynamic episodes per weather (default 1)"
    )
    p.add_argument(
        "--max-probes", type=int, default=None, help="at most N probes per condition (a reduced panel)"
    )
    p.add_argument(
        "--panel-file",
        type=Path,
        default=None,
        help="JSON list of panel entries (name, bundle, part, fault, corl, hours) instead of the committed panel",
    )
    p.add_argument("--no-progress", action="store_true")
    return p


def _run(argv: list[str]) -> int:
    from sncm.evaluation.monitor_drive import StreamPlan, drive_entry

    args = _run_parser().parse_args(argv)
    panel = load_panel(args.panel_file) if args.panel_file else PANEL
    names = [n.strip() for n in args.only.split(",")] if args.only else [e.name for e in panel]
    plan = StreamPlan(corl_episodes=args.corl_episodes, hours_s=args.hours_s, max_probes=args.max_probes)
    for name in names:
        e = entry(name, panel)
        bundle = args.panel_dir / "bundles" / e.bundle
        if not (bundle / "manifest.json").exists():
            print(f"sncm-bench monitor: {name}: no bundle at {bundle} yet, skipped", file=sys.stderr)
            continue
        print(f"=== {name} ({e.part}{', fault ' + e.fault if e.fault else ''})", flush=True)
        drive_entry(
            e, bundle, args.out / "cells" / name, plan, workers=args.workers, progress=not args.no_progress
        )
    return 0


def _report(argv: list[str]) -> int:
    from sncm.evaluation.monitor_report import main as report

    return report(argv)


def _pack(argv: list[str]) -> int:
    from sncm.evaluation.monitor_report import pack
    from sncm.passages import pack_demonstrations

    p = argparse.ArgumentParser(
        prog="sncm-bench monitor pack", description="Copy the driven panel's records into a folder to commit."
    )
    p.add_argument("--out", type=Path, required=True, help="the folder `sncm-bench monitor run` wrote")
    p.add_argument(
        "--panel-dir", type=Path, default=Path("runs/panel"), help="the bundles (their references)"
    )
    p.add_argument("--dest", type=Path, required=True, help="where to write cells/<entry>/")
    p.add_argument(
        "--demonstrations",
        type=Path,
        default=None,
        help="also write their targets as DEST/demonstrations.npz",
    )
    args = p.parse_args(argv)
    names = pack(args.out, args.panel_dir, args.dest)
    print(f"packed {len(names)} entries into {args.dest / 'cells'}: {', '.join(names)}")
    if args.demonstrations is not None:
        n = pack_demonstrations(args.demonstrations, args.dest / "demonstrations.npz")
        print(f"wrote the targets of {n} demonstration frames to {args.dest / 'demonstrations.npz'}")
    return 0


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("run", "report", "pack"):
        print("usage: sncm-bench monitor {run,report,pack} ... (--help after any)", file=sys.stderr)
        return 2
    try:
        return {"run": _run, "report": _report, "pack": _pack}[argv[0]](argv[1:])
    except (SNCMError, ValueError, RuntimeError) as exc:
        print(f"sncm-bench monitor: error: {exc}", file=sys.stderr)
        return 2
