"""``sncm-bench monitor``: the monitor's evaluation on real traffic.

    sncm-bench monitor run --panel-dir runs/panel --out benchmarks/results/monitor_eval [--only a,b]
    sncm-bench monitor report --run runs/monitor_eval [--out DIR]
    sncm-bench monitor pack --run runs/monitor_eval --panel-dir runs/panel --out DIR [--demonstrations D]

``run`` drives every panel entry whose bundle exists (``sncm.evaluation.monitor_drive``; resumable:
finished entries are kept); ``pack`` copies the finished entries' records (the traffic log compacted)
and the demonstrations' targets into a folder to commit, which ``report`` reads without the panel's
bundles (``--run DIR --panel-dir DIR --demonstrations DIR/demonstrations.npz``); ``report`` replays the recorded traffic through the service's own
monitor code and writes the records, the tables and the PNGs (``sncm.evaluation.monitor_report``).
This is the monitor evaluation's one CLI.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sncm.cli import ArgumentParser
from sncm.errors import SNCMError
from sncm.evaluation.bench import add_workers_args, workers_from
from sncm.evaluation.monitor_panel import DEV, HELD_OUT, PANEL, SPLIT, SPLITS, entry, load_panel, read_panel
from sncm.evaluation.monitor_replay import bundle_path


def _run_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="sncm-bench monitor run", description="Drive the monitor evaluation's panel.")
    p.add_argument(
        "--panel-dir",
        type=Path,
        nargs="+",
        required=True,
        help="folders holding bundles/<name> (an experiments/monitor_panel*.toml run's export stages)",
    )
    p.add_argument("--out", type=Path, required=True, help="results folder (cells/<entry>/...)")
    p.add_argument(
        "--only", default=None, help="comma list of entry names (default: every entry with a bundle)"
    )
    add_workers_args(p)
    p.add_argument(
        "--hours-s",
        type=float,
        default=1800.0,
        help="CoRL2017 episodes for the hours entries, per condition, until their time budgets sum to this "
        "many seconds (episodes end at the goal, so less is driven)",
    )
    p.add_argument("--corl-episodes", type=int, default=1, help="navigation_dynamic episodes per weather")
    p.add_argument(
        "--max-probes", type=int, default=None, help="at most N probes per condition (a reduced panel)"
    )
    p.add_argument(
        "--panel-file",
        type=Path,
        default=None,
        help="a panel file (TOML like evaluation/panels/grid.toml, or a JSON list of entries) instead of the grid panel",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _run(argv: list[str]) -> int:
    from sncm.evaluation.monitor_drive import StreamPlan, drive_entry

    args = _run_parser().parse_args(argv)
    panel = load_panel(args.panel_file) if args.panel_file else PANEL
    names = [n.strip() for n in args.only.split(",")] if args.only else [e.name for e in panel]
    counts = {"corl_episodes": args.corl_episodes, "hours_s": args.hours_s, "max_probes": args.max_probes}
    drive = (
        read_panel(args.panel_file).drive
        if args.panel_file and Path(args.panel_file).suffix != ".json"
        else {}
    )
    plan = StreamPlan.from_drive(drive or {}, **counts)  # the panel file's conditions, the flags' counts
    for name in names:
        e = entry(name, panel)
        bundle = bundle_path(args.panel_dir, e.bundle)
        if not (bundle / "manifest.json").exists():
            print(f"sncm-bench monitor: {name}: no bundle at {bundle} yet, skipped", file=sys.stderr)
            continue
        print(f"=== {name} ({e.part}{', fault ' + e.fault if e.fault else ''})", flush=True)
        drive_entry(
            e,
            bundle,
            args.out / "cells" / name,
            plan,
            workers=workers_from(args),
            progress=not args.no_progress,
        )
    return 0


def _report_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog="sncm-bench monitor report",
        description="Score the recorded panel traffic.",
    )
    p.add_argument(
        "--run",
        type=Path,
        action="append",
        default=None,
        help="a folder `sncm-bench monitor run` wrote (cells/), or its packed traffic; repeat it to "
        "score several together (then --out is needed)",
    )
    p.add_argument(
        "--panel-dir",
        type=Path,
        nargs="+",
        default=[Path("runs/panel")],
        help="folders holding bundles/<name> (their references)",
    )
    p.add_argument(
        "--out", type=Path, default=None, help="where to write the report (default: the one --run)"
    )
    p.add_argument(
        "--demonstrations",
        type=Path,
        default=None,
        help="rebuild the reference from these recorded demonstrations with this code (design work on the "
        "development part) instead of reading each bundle's",
    )
    p.add_argument(
        "--reference-config",
        default=None,
        help="with --demonstrations: JSON of ReferenceConfig fields to change, e.g. '{\"shift_bound\": 0.25}'",
    )
    p.add_argument(
        "--passage-rules",
        default=None,
        help="with --demonstrations: JSON of PassageRules fields to change, e.g. '{\"stuck_after_frames\": -1}'",
    )
    p.add_argument("--part", choices=(DEV, HELD_OUT, "all"), default="all", help="which cells to report")
    p.add_argument(
        "--split",
        type=int,
        default=None,
        help="the split whose development / held-out parts the cells are in (default: the --panel-file's default "
        "split, else the grid panel's latest, evaluation/panels/grid.toml)",
    )
    p.add_argument(
        "--panel-file",
        type=Path,
        default=None,
        help="the panel file whose splits the cells fall in (default: the grid panel's)",
    )
    p.add_argument(
        "--no-route-hints",
        action="store_true",
        help="judge the traffic as if its clients had sent no route hint (route_heading_deg): the same "
        "cells with and without it",
    )
    p.add_argument(
        "--from-records",
        action="store_true",
        help="only rebuild report.md and the PNG from the records in --out (cells.jsonl, results.json)",
    )
    return p


def _config(cls, text: str | None, flag: str):
    """``cls`` with the fields a flag's JSON changes (none: the defaults); ValueError naming the flag."""
    try:
        return cls(**(json.loads(text) if text else {}))
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{flag} {text!r}: {exc}") from None


def _design_reference(args):
    """The reference rebuilt from --demonstrations with --reference-config / --passage-rules."""
    from sncm.monitor import PassageRules, ReferenceConfig
    from sncm.monitor.demonstrations import reference_from

    cfg = _config(ReferenceConfig, args.reference_config, "--reference-config")
    rules = _config(PassageRules, args.passage_rules, "--passage-rules")
    return reference_from(args.demonstrations, rules=rules, cfg=cfg)


def _report(argv: list[str]) -> int:
    from sncm.evaluation.monitor_report import evaluate, only_part, rebuild, write_report

    p = _report_parser()
    args = p.parse_args(argv)
    if args.from_records and args.out is not None:
        print(rebuild(args.out))
        return 0
    if not args.run:
        p.error("--run is required (the folder `sncm-bench monitor run` wrote), or --from-records with --out")
    if len(args.run) > 1 and args.out is None:
        p.error("several --run folders need --out (where the report goes)")
    dest = args.out or args.run[0]
    if args.from_records:
        print(rebuild(dest))
        return 0
    ref = _design_reference(args) if args.demonstrations is not None else None
    panel = read_panel(args.panel_file) if args.panel_file else None
    splits = panel.splits if panel else SPLITS
    args.split = args.split if args.split is not None else (panel.default_split if panel else SPLIT)
    if args.split not in {s.number for s in splits}:
        p.error(f"--split {args.split}: the panel's splits are {sorted(s.number for s in splits)}")
    res = evaluate(
        args.run,
        args.panel_dir,
        (lambda e: ref) if ref is not None else None,
        args.split,
        panel and splits,
        route_hints=not args.no_route_hints,
    )
    res["split"] = args.split
    if ref is not None:
        dest.mkdir(parents=True, exist_ok=True)
        (dest / "reference.json").write_text(json.dumps(ref.to_json(), indent=1))
    if args.part != "all":
        res = only_part(res, args.part)
    print(write_report(res, dest, ["sncm-bench", "monitor", "report", *argv]))
    return 0


def _pack(argv: list[str]) -> int:
    from sncm.evaluation.monitor_replay import pack
    from sncm.monitor.demonstrations import pack_demonstrations

    p = ArgumentParser(
        prog="sncm-bench monitor pack", description="Copy the driven panel's records into a folder to commit."
    )
    p.add_argument("--run", type=Path, required=True, help="the folder `sncm-bench monitor run` wrote")
    p.add_argument(
        "--panel-dir",
        type=Path,
        nargs="+",
        default=[Path("runs/panel")],
        help="folders holding bundles/<name> (their references)",
    )
    p.add_argument("--out", type=Path, required=True, help="where to write cells/<entry>/")
    p.add_argument(
        "--demonstrations",
        type=Path,
        default=None,
        help="also write their targets as OUT/demonstrations.npz",
    )
    args = p.parse_args(argv)
    names = pack(args.run, args.panel_dir, args.out)
    print(f"packed {len(names)} entries into {args.out / 'cells'}: {', '.join(names)}")
    if args.demonstrations is not None:
        n = pack_demonstrations(args.demonstrations, args.out / "demonstrations.npz")
        print(f"wrote the targets of {n} demonstration frames to {args.out / 'demonstrations.npz'}")
    return 0


USAGE = """usage: sncm-bench monitor {run,report,pack} ...

  run     drive a panel's entries through served bundles (the traffic log, the junction truth)
  report  replay the traffic through the monitor and score every cell (AUROC, delays, baselines)
  pack    copy a driven panel's records and traffic into a folder to commit

--help after any of them for its options."""


def main(argv: list[str]) -> int:
    if argv and argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0
    if not argv or argv[0] not in ("run", "report", "pack"):
        print(USAGE, file=sys.stderr)
        return 2
    try:
        return {"run": _run, "report": _report, "pack": _pack}[argv[0]](argv[1:])
    except (SNCMError, ValueError, RuntimeError) as exc:
        print(f"sncm-bench monitor: error: {exc}", file=sys.stderr)
        return 2
