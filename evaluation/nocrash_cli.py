"""``sncm-bench nocrash``: the command line of the NoCrash benchmark (``sncm.evaluation.nocrash``).

sncm-bench nocrash --bundle DIR --out DIR [--tasks ...] [--conditions ...]
sncm-bench nocrash report DIR [--expert DIR] [--out DIR]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sncm.cli import ArgumentParser
from sncm.clients.errors import ActClientError
from sncm.errors import SNCMError
from sncm.evaluation.bench import (
    _csv,
    add_agent_args,
    add_source_args,
    add_workers_args,
    drive_source,
    report_command,
    workers_from,
)
from sncm.evaluation.nocrash import (
    ALL_CONDITION_NAMES,
    CONDITION_NAMES,
    EPISODES_FILE,
    REPETITIONS,
    REPORT_FILE,
    RESULT_FILE,
    ROUTE_SEEDS,
    ROUTES,
    SUCCESS_PNG,
    TASKS,
    NoCrashProtocol,
    _load,
    check_same_episodes,
    markdown,
    nocrash,
    rebuild_result,
    write_outputs,
)
from sncm.evaluation.scripted import SCRIPTED


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: a comma list of weather ids") from None


def parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog="sncm-bench nocrash",
        description="NoCrash on the embedded towns: empty / regular / dense traffic, a collision fails the "
        "episode, mean ± sd over repetitions. 'sncm-bench nocrash report DIR' rebuilds a report from its records.",
    )
    add_source_args(
        p,
        ("expert", *SCRIPTED),
        "the expert (the ceiling) or a scripted reference driver (blind: the expert that ignores traffic)",
    )
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output folder (episodes.jsonl, results.json, report.md, success.png)",
    )
    p.add_argument("--name", default=None, help="policy name in the report")
    p.add_argument("--routes", choices=tuple(ROUTE_SEEDS), default="test", dest="split", help="route set")
    p.add_argument("--routes-per-town", type=int, default=ROUTES, help=f"a prefix of the {ROUTES} routes")
    p.add_argument(
        "--repetitions",
        type=int,
        default=REPETITIONS,
        help="traffic seeds per episode",
    )
    p.add_argument(
        "--tasks", type=_csv(TASKS), default=",".join(TASKS), help=f"comma list of {', '.join(TASKS)}"
    )
    p.add_argument(
        "--conditions",
        type=_csv(ALL_CONDITION_NAMES),
        default=",".join(CONDITION_NAMES),
        help=f"comma list of {', '.join(ALL_CONDITION_NAMES)}",
    )
    p.add_argument("--weathers", type=_ints, default=None, help="keep only these weather ids (a reduced run)")
    p.add_argument(
        "--expert",
        type=Path,
        default=None,
        help="the expert's NoCrash result on the same episodes (shares of its success)",
    )
    add_workers_args(p)
    p.add_argument("--restart", action="store_true", help="discard the episodes already in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_agent_args(p.add_argument_group("the agent (served policies)"))
    return p


def report_main(argv: list[str]) -> int:
    p = ArgumentParser(
        prog="sncm-bench nocrash report", description="Rebuild a NoCrash report from its records."
    )
    p.add_argument("folder", type=Path, help="the result's folder (episodes.jsonl[.gz] and results.json)")
    p.add_argument(
        "--expert", type=Path, default=None, help="the expert's NoCrash result (shares of its success)"
    )
    p.add_argument("--out", type=Path, default=None, help="folder to write to (default: the result's folder)")
    args = p.parse_args(argv)
    return report_command(
        "sncm-bench nocrash report",
        rebuild_result,
        write_outputs,
        markdown,
        args.folder,
        args.out,
        expert_dir=args.expert,
    )


def main(argv: list[str]) -> int:
    if argv and argv[0] == "report":
        return report_main(argv[1:])
    args = parser().parse_args(argv)
    try:
        protocol = NoCrashProtocol(
            tasks=args.tasks,
            conditions=args.conditions,
            routes=args.routes_per_town,
            repetitions=args.repetitions,
            split=args.split,
            weathers=args.weathers,
        )
        common = {
            "workers": workers_from(args),
            "restart": args.restart,
            "progress": not args.no_progress,
            "command": ["sncm-bench", "nocrash", *argv],
            "expert_dir": args.expert,
        }
        if args.expert is not None:
            check_same_episodes({"protocol": protocol.to_dict()}, _load(args.expert))
        result = drive_source(args, lambda spec, **kw: nocrash(protocol, spec, args.out, **kw, **common))
    except (SNCMError, ActClientError, ValueError, RuntimeError) as exc:
        print(f"sncm-bench nocrash: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"sncm-bench nocrash: interrupted; finished episodes are in {args.out / EPISODES_FILE} (run again to resume)",
            file=sys.stderr,
        )
        return 130
    print(markdown(result))
    print(f"written: {args.out / RESULT_FILE}, {args.out / REPORT_FILE}, {args.out / SUCCESS_PNG}")
    return 0
