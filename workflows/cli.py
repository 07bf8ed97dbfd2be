"""``sncm``: the project's front door. ``sncm demo`` runs the whole system end to end.

sncm demo --out runs/demo            # about 15 minutes on 2 cores
sncm demo --quick --out runs/quick   # a smoke run of about 2 minutes
sncm study --out runs/study          # SNCM against CIL (see sncm.workflows.study)
sncm study report runs/study         # merge finished study runs into the report
sncm study pack runs/study DEST      # the finished jobs' records (no data, no models), to commit
sncm study job / assemble ...        # a study run as an experiment, laid out for the report (experiments/study_converged.toml)
sncm experiment run experiments/F.toml [--quick] [--ray [ADDRESS]]   # stages keyed by their inputs
sncm results check | fetch [--store DIR|URL]   # the results' files kept out of the tree
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sncm.cli import ArgumentParser


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="sncm", description="sncm: train, export, serve and benchmark SNCM policies.")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser(
        "demo",
        help="collect -> train -> export -> serve -> drive -> report, in one run folder",
        description="End to end on this machine: record expert driving in the simulator, train SNCM "
        "for a fixed number of steps with the default recipe, export it (the monitor's reference from the "
        "training demonstrations), serve it, drive a reduced CoRL2017 benchmark, the junction test and "
        "NoCrash-regular through /act; then serve the released best policy and drive the same junction "
        "test; print both policies' tables and both monitors' verdicts. Every artefact stays in --out.",
    )
    d.add_argument("--out", type=Path, default=Path("runs/demo"), help="run folder")
    d.add_argument("--quick", action="store_true", help="a smoke run of about 2 minutes (toy amounts)")
    d.add_argument("--force", action="store_true", help="empty --out first if it holds an earlier run")
    from sncm.workflows.demo import DEFAULT, QUICK

    def preset(field: str) -> str:  # none given: the demo's own value (read from its configs)
        return f"(none given: {getattr(DEFAULT, field)}; with --quick {getattr(QUICK, field)})"

    d.add_argument(
        "--train-episodes",
        type=int,
        default=None,
        help=f"expert episodes recorded for training {preset('train_episodes')}",
    )
    d.add_argument("--train-steps", type=int, default=None, help=f"optimizer steps {preset('train_steps')}")
    d.add_argument(
        "--train-minutes",
        type=float,
        default=None,
        help=f"a time budget that may stop training earlier, in minutes (0 = none) {preset('train_minutes')}",
    )
    d.add_argument("--bench-episodes", type=int, default=None, help="benchmark episodes per task and weather")
    d.add_argument(
        "--workers",
        type=int,
        default=None,
        help=f"worker processes for collecting and driving {preset('bench_workers')}",
    )
    d.add_argument("--matching-weight", type=float, default=None, help="SNCM's w_a (0 = plain CIL)")
    d.add_argument(
        "--dagger-rounds",
        type=int,
        default=None,
        help=f"DAgger rounds after the first training (0 = none) {preset('dagger_rounds')}",
    )
    d.add_argument("--dagger-episodes", type=int, default=None, help="episodes the policy drives per round")
    d.add_argument(
        "--released",
        type=Path,
        default=None,
        help="the bundle served beside the trained one (none given: the released best policy, "
        "benchmarks/results/nocrash/policy_v3/bundle)",
    )
    d.add_argument("--no-released", action="store_true", help="serve and drive the trained policy only")
    d.add_argument("--no-progress", action="store_true", help="no progress bars while driving")
    from sncm.workflows.study import add_parser

    add_parser(sub)
    sub.add_parser(
        "results",
        help="the results' files kept out of the tree: sncm results check | fetch [--store DIR|URL]",
        add_help=False,
    )
    e = sub.add_parser("experiment", help="an experiment file's stages, keyed by their inputs")
    e.add_subparsers(dest="experiment_command", required=True).add_parser(
        "run",
        help="run them: sncm experiment run FILE [--quick] [--set K=V] [--until STAGE] [--ray [ADDRESS]]",
        add_help=False,
    )
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:2] == ["experiment", "run"]:
        from sncm.workflows.experiment import main as experiment

        return experiment(argv[2:])
    if argv[:1] == ["results"]:
        from sncm.workflows.results_store import main as results

        return results(argv[1:])
    if argv[:2] == ["study", "report"]:
        from sncm.workflows.study_report import main as report

        return report(argv[2:])
    if argv[:2] in (["study", "job"], ["study", "assemble"]):
        from sncm.workflows.study_assemble import main as assemble

        return assemble(argv[1:])
    if argv[:2] == ["study", "pack"]:
        from sncm.workflows.study_pack import main as pack

        return pack(argv[2:])
    args = build_parser().parse_args(argv)
    if args.command == "study":
        return _study(args)
    from dataclasses import replace

    from sncm.errors import SNCMError
    from sncm.workflows.demo import config_for, run_demo

    try:
        cfg = config_for(
            args.quick,
            train_episodes=args.train_episodes,
            train_steps=args.train_steps,
            train_minutes=args.train_minutes,
            bench_workers=args.workers,
            matching_weight=args.matching_weight,
            dagger_rounds=args.dagger_rounds,
            dagger_episodes=args.dagger_episodes,
        )
        if args.no_released or args.released is not None:
            cfg = replace(cfg, released=None if args.no_released else str(args.released))
        if args.bench_episodes is not None:
            cfg = replace(cfg, bench=replace(cfg.bench, episodes=args.bench_episodes))
        run_demo(args.out, cfg, force=args.force, progress=not args.no_progress)
    except (SNCMError, ValueError, FileExistsError, RuntimeError) as exc:
        print(f"sncm demo: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sncm demo: interrupted", file=sys.stderr)
        return 130
    return 0


def _study(args) -> int:
    from sncm.errors import SNCMError
    from sncm.workflows.study import main as study

    try:
        return study(args)
    except (SNCMError, ValueError, RuntimeError, OSError) as exc:
        print(f"sncm study: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sncm study: interrupted; run the same command again to continue", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
