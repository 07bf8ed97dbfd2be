"""``sncm-bench``: the CoRL2017 closed-loop benchmark on the embedded simulator, with the command
mismatch rate.

    sncm-bench --policy expert --out runs/bench/expert               # the upper reference, no network
    sncm-bench --url http://127.0.0.1:8000 --out runs/bench/mine     # a running sncm-serve
    sncm-bench --bundle runs/demo/bundle --out runs/bench/mine       # starts sncm-serve itself
    sncm-bench compare runs/bench/expert/results.json runs/bench/mine/results.json
    sncm-bench report runs/bench/mine                # rebuild the summary, Markdown and PNGs from the records
    sncm-bench junctions --bundle runs/demo/bundle --out runs/junctions/mine   # the junction test

``--out DIR`` receives ``episodes.jsonl`` (one record per finished episode, ``sncm.evaluation.records``;
running the same command again resumes), ``results.json`` (with a ``provenance`` block: commit,
command, packages, the bundle's sha256), ``report.md``, ``success.png`` and ``confusion.png`` (and
``serve.log`` with ``--bundle``). Exit status: 0 done, 2 bad arguments or input, 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from sncm import machine, provenance
from sncm.cli import ArgumentParser
from sncm.clients.agent import CIL_BRAKE_THRESHOLD, CIL_SPEED_CAP, PostProcessConfig
from sncm.clients.client import ActClient
from sncm.clients.errors import ActClientError
from sncm.clients.serve import ServeProcess
from sncm.errors import SNCMError
from sncm.evaluation import records as record_files
from sncm.evaluation.metrics import summarise
from sncm.evaluation.protocol import (
    ALL_CONDITION_NAMES,
    CONDITION_NAMES,
    DEFAULT_EPISODES,
    TASKS,
    Protocol,
    build_episodes,
)
from sncm.evaluation.ray_runner import ON_ERROR, RayOptions
from sncm.evaluation.report import compare, markdown_report, plot_confusion, plot_success
from sncm.evaluation.runner import DriverSpec, RunStats, read_results, run_episodes

RESULT_FORMAT = "sncm-bench/1"
EPISODES_FILE = "episodes.jsonl"
RESULT_FILE = "results.json"
REPORT_FILE = "report.md"
SUCCESS_PNG = "success.png"
CONFUSION_PNG = "confusion.png"
BENCH_SERVE_ARGS = ("--max-wait-ms", "0")  # agents step one at a time: waiting for a batch only adds latency
SUBCOMMANDS = ("corl", "run", "compare", "report", "junctions", "monitor", "nocrash")


def _csv(choices: tuple[str, ...]):
    def parse(text: str) -> tuple[str, ...]:
        items = tuple(t.strip() for t in text.split(",") if t.strip())
        bad = [t for t in items if t not in choices]
        if bad or not items:
            raise argparse.ArgumentTypeError(f"{text!r}: choose from {', '.join(choices)}")
        return items

    return parse


def run_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog="sncm-bench corl",
        description="CoRL2017 benchmark on the embedded simulator "
        "(success, completion, km per infraction, command mismatch rate). `sncm-bench corl` and "
        "plain `sncm-bench` are the same command.",
        epilog="The other evaluations, --help after each: 'sncm-bench nocrash' (NoCrash: empty, "
        "regular, dense traffic), 'sncm-bench junctions' (the junction test), 'sncm-bench monitor "
        "{run,report,pack}' (the monitor on real traffic), 'sncm-bench compare A.json B.json' (two "
        "results side by side), 'sncm-bench report DIR' (rebuild a run's report from its records). "
        "Running the same command again resumes from --out/episodes.jsonl.",
    )
    add_source_args(p, ("expert",), "expert: the simulator's expert, no network (upper reference)")
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output folder (episodes.jsonl, results.json, report.md, PNGs)",
    )
    p.add_argument(
        "--name", default=None, help="policy name in tables (default: expert or the served model version)"
    )
    p.add_argument(
        "--episodes",
        type=int,
        default=DEFAULT_EPISODES,
        help="start/goal pairs per task and weather (CoRL2017's)",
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
    p.add_argument("--seed", type=int, default=0, help="seed of the episode sets (fixed per town and seed)")
    add_workers_args(p)
    p.add_argument("--restart", action="store_true", help="discard the episodes already in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_agent_args(p.add_argument_group("the agent (served policies)"))
    return p


def add_source_args(p: argparse.ArgumentParser, policies: tuple[str, ...], policy_help: str) -> None:
    """The driver a command drives with, exactly one of: ``--url`` (a running server), ``--bundle``
    (served for the run) or ``--policy`` (a driver without a network); ``drive_source`` reads them."""
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--url", help="base URL of a running sncm-serve (drives through POST /act)")
    src.add_argument(
        "--bundle", type=Path, help="bundle folder: start sncm-serve on a free loopback port for the run"
    )
    src.add_argument("--policy", choices=policies, help=policy_help)


def report_command(prog: str, rebuild, write, markdown, folder: Path, out: Path | None, **kw) -> int:
    """A ``report`` subcommand's body: ``rebuild(folder, **kw)`` from the records, ``write(doc, out or
    folder)``, print the report and the files written; 2 with the message on bad records."""
    try:
        doc = rebuild(folder, **kw)
    except (ValueError, SNCMError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    paths = write(doc, out or folder)
    print(markdown(doc))
    print("written: " + ", ".join(str(v) for v in paths.values()))
    return 0


def add_workers_args(p, what: str = "episode") -> None:
    """Where the episodes run: ``--workers N`` local processes, or ``--ray [ADDRESS]`` Ray tasks."""
    p.add_argument("--workers", type=int, default=2, help=f"{what} worker processes")
    p.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help=f"run each {what} as a Ray task instead (the ray extra): without ADDRESS a local Ray, with one "
        "(host:port, or auto) an existing cluster; records are kept here and the same command resumes",
    )
    p.add_argument(
        "--ray-on-error",
        choices=ON_ERROR,
        default="stop",
        help=f"with --ray: a task that raises is reported with its {what} id, then the run stops or goes on",
    )


def workers_from(args) -> int | RayOptions:
    """``--workers`` (checked) or the ``RayOptions`` of ``--ray``."""
    if getattr(args, "ray", None) is not None:
        return RayOptions(address=args.ray or None, on_error=args.ray_on_error)
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    return args.workers


def workers_label(workers: int | RayOptions) -> int | str:
    """What a result document records of where its episodes ran."""
    return workers.describe() if isinstance(workers, RayOptions) else workers


def add_agent_args(g) -> None:
    """The served agent's options (wire form, CIL's post-processing), shared with ``sncm-bench junctions``."""
    g.add_argument(
        "--json-body", action="store_true", help="send /act as JSON with base64 (default: the binary body)"
    )
    g.add_argument(
        "--transport",
        choices=("http", "grpc"),
        default="http",
        help="http: POST /act; grpc: the Open Inference Protocol's ModelInfer over gRPC "
        "(the grpc extra; with --url, name the server's gRPC port with --grpc-target)",
    )
    g.add_argument(
        "--grpc-target", help="HOST:PORT of a running server's gRPC endpoint (--url --transport grpc)"
    )
    g.add_argument("--image-format", choices=("raw", "png", "jpeg"), default="raw", help="frame encoding")
    g.add_argument(
        "--no-post-process", action="store_true", help="the raw network output, without CIL's rules"
    )
    g.add_argument(
        "--brake-threshold", type=float, default=CIL_BRAKE_THRESHOLD, help="brake below this -> 0 (CIL 0.1)"
    )
    g.add_argument(
        "--speed-cap",
        type=float,
        default=CIL_SPEED_CAP,
        help="[m/s] no throttle above this unless braking (CIL 10; <= 0 disables)",
    )
    g.add_argument(
        "--no-avoid-stopping",
        action="store_true",
        help="drop CIL's restart rule (it acts only with a bundle that predicts speed)",
    )


def _post(args: argparse.Namespace) -> PostProcessConfig:
    if args.no_post_process:
        return PostProcessConfig.none()
    return PostProcessConfig(
        brake_threshold=args.brake_threshold,
        speed_cap=args.speed_cap if args.speed_cap > 0 else None,
        avoid_stopping=not args.no_avoid_stopping,
    )


def served_policy_info(url: str) -> dict:
    """Name and version of the model a server serves (from ``/monitor``'s model block)."""
    with ActClient(url, timeout=30.0) as client:
        client.wait_until_ready(60.0)
        model = client.monitor().get("model", {})
    return {
        "kind": "served",
        "url": url,
        "model_name": model.get("model_name"),
        "model_version": model.get("model_version"),
        "source_checkpoint_sha256": model.get("source_checkpoint_sha256"),
        "bundle": model.get("bundle"),
        "int8": model.get("int8"),
        "backend": model.get("backend"),
    }


def build_result(
    records: list[dict],
    protocol: Protocol,
    policy: dict,
    stats: RunStats,
    workers: int,
    post: PostProcessConfig | None,
    total: int,
    provenance: dict | None = None,
) -> dict:
    """The ``results.json`` document."""
    return {
        "format": RESULT_FORMAT,
        "created_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": machine.describe(),  # the CPU the figures come from (with the policy's backend, int8)
        "provenance": provenance,  # commit, command, packages, inputs' sha256 (sncm.provenance)
        "policy": policy,
        "protocol": protocol.to_dict(),
        "post_process": post.to_dict() if post else None,
        "episodes_total": total,
        "finished": len(records),
        "resumed": stats.resumed,
        "workers": workers_label(workers),
        "wall_s": stats.wall_s,
        "episodes_per_s": stats.episodes_per_s,
        "steps_per_s": stats.steps_per_s,
        "summary": summarise(records, protocol.conditions, protocol.tasks),
    }


def write_outputs(result: dict, out: Path) -> dict[str, Path]:
    """results.json, report.md and the two PNGs in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / RESULT_FILE, "markdown": out / REPORT_FILE}
    paths["json"].write_text(json.dumps(result, indent=1))
    paths["markdown"].write_text(markdown_report(result))
    paths["success_png"] = plot_success(result, out / SUCCESS_PNG)
    paths["confusion_png"] = plot_confusion(result, out / CONFUSION_PNG)
    return paths


def run_key(spec: DriverSpec, info: dict | None, **settings) -> str:
    """A digest of every setting besides the episode specs that changes outcomes: the driver kind,
    post-processing (brake threshold, speed cap), the wire form, the served bundle's identity
    (source checkpoint sha256, int8, version) and ``settings`` (nocrash, traffic scale, ...)."""
    import hashlib

    info = info or {}
    doc = {
        "kind": spec.kind,
        "post": spec.post.to_dict() if spec.kind == "http" else None,
        "wire": (["grpc"] if spec.grpc_target else [spec.binary, spec.image_format])
        if spec.kind == "http"
        else None,
        "model": [info.get("source_checkpoint_sha256"), info.get("int8"), info.get("model_version")],
        **settings,
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]


def benchmark(
    protocol: Protocol,
    spec: DriverSpec,
    out: Path,
    *,
    info: dict | None = None,
    workers: int = 2,
    restart: bool = False,
    progress: bool = True,
    inputs: dict | None = None,
    command: list[str] | None = None,
) -> dict:
    """Run (or resume) the benchmark with the driver ``spec`` and write its outputs to ``out``.
    ``inputs``: named files behind the run (the bundle), ``command`` the command line (default
    ``sys.argv``), for the provenance block."""
    out.mkdir(parents=True, exist_ok=True)
    episodes_path = out / EPISODES_FILE
    if restart and episodes_path.exists():
        episodes_path.unlink()
    specs = build_episodes(protocol)
    prov = provenance.describe(base=out, command=command, inputs=inputs)  # the code as the run starts
    key = run_key(spec, info, nocrash=protocol.nocrash, traffic_scale=protocol.traffic_scale)
    records, stats = run_episodes(
        specs,
        spec,
        policy=spec.name,
        results_path=episodes_path,
        workers=workers,
        nocrash=protocol.nocrash,
        progress=progress,
        run_key=key,
    )
    info = {**(info or {"kind": spec.kind}), "name": spec.name}
    if info.get("bundle"):
        info["bundle"] = provenance.local_path(info["bundle"], out)
    result = build_result(
        records,
        protocol,
        info,
        stats,
        workers,
        spec.post if spec.kind == "http" else None,
        len(specs),
        provenance={**prov, "wall_s": round(stats.wall_s, 2)},
    )
    write_outputs(result, out)
    return result


def served_spec(
    url: str, args: argparse.Namespace, grpc_target: str | None = None
) -> tuple[DriverSpec, dict]:
    """The driver for the policy served at ``url`` (over gRPC at ``grpc_target`` when given), named
    after its model unless ``--name``."""
    info = served_policy_info(url)
    if grpc_target:
        info["transport"], info["grpc_target"] = "grpc", grpc_target
    label = args.name or f"{info['model_name']}:{info['model_version']}"
    spec = DriverSpec(
        "http",
        label,
        url=url,
        binary=not args.json_body,
        image_format=args.image_format,
        post=_post(args),
        grpc_target=grpc_target,
    )
    return spec, info


def _grpc_transport(args: argparse.Namespace) -> bool:
    if getattr(args, "transport", "http") != "grpc":
        if getattr(args, "grpc_target", None):
            raise SystemExit("sncm-bench: error: --grpc-target needs --transport grpc")
        return False
    if args.policy:
        raise SystemExit("sncm-bench: error: --transport grpc drives a served policy (--url or --bundle)")
    if args.url and not args.grpc_target:
        raise SystemExit("sncm-bench: error: --url --transport grpc needs --grpc-target HOST:PORT")
    if args.bundle and args.grpc_target:
        raise SystemExit("sncm-bench: error: --bundle serves its own gRPC port; --grpc-target is for --url")
    return True


REMOVED_FLAGS = ("--nocrash", "--traffic-scale")  # NoCrash has its own command since issue 22


def drive_source(args: argparse.Namespace, run) -> dict:
    """``run(spec, **kw)`` with the driver the command line names: ``--policy expert``, a scripted
    ``--policy``, ``--url`` (a running server), or ``--bundle`` (served on a free loopback port for the
    run, its log in ``args.out``); ``kw`` carries the served model's ``info`` and the ``inputs`` whose
    sha256 the provenance records. One copy for ``sncm-bench``, ``junctions`` and ``nocrash``."""
    grpc = _grpc_transport(args)
    if args.policy == "expert":
        return run(DriverSpec("expert", args.name or "expert"))
    if args.policy:
        return run(DriverSpec("scripted", args.name or f"scripted-{args.policy}", script=args.policy))
    if args.url:
        spec, info = served_spec(args.url, args, args.grpc_target if grpc else None)
        return run(spec, info=info)
    args.out.mkdir(parents=True, exist_ok=True)
    with ServeProcess(
        args.bundle, log_path=args.out / "serve.log", extra_args=BENCH_SERVE_ARGS, grpc=grpc
    ) as server:
        spec, info = served_spec(server.url, args, server.grpc_target)
        return run(spec, info=info, inputs={"bundle": args.bundle})


def _run(argv: list[str]) -> int:
    gone = [a for a in argv if a.split("=")[0] in REMOVED_FLAGS]
    if gone:
        print(
            f"sncm-bench: error: {', '.join(gone)} is gone: NoCrash (a collision fails the episode, its own "
            "traffic, routes and time-out) is 'sncm-bench nocrash' (--help there)",
            file=sys.stderr,
        )
        return 2
    args = run_parser().parse_args(argv)
    try:
        protocol = Protocol(
            tasks=args.tasks,
            conditions=args.conditions,
            episodes=args.episodes,
            seed=args.seed,
        )
        common = {
            "workers": workers_from(args),
            "restart": args.restart,
            "progress": not args.no_progress,
            "command": ["sncm-bench", *argv],
        }
        result = drive_source(args, lambda spec, **kw: benchmark(protocol, spec, args.out, **kw, **common))
    except (SNCMError, ActClientError, ValueError, RuntimeError) as exc:
        print(f"sncm-bench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"sncm-bench: interrupted; finished episodes are in {args.out / EPISODES_FILE} (run again to resume)",
            file=sys.stderr,
        )
        return 130
    print(markdown_report(result))
    print(
        f"written: {args.out / RESULT_FILE}, {args.out / REPORT_FILE}, {args.out / SUCCESS_PNG}, "
        f"{args.out / CONFUSION_PNG}"
    )
    return 0


def _load_result(path: str) -> dict:
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{p}: cannot read a results.json ({exc})") from None
    if doc.get("format") != RESULT_FORMAT:
        raise ValueError(
            f"{p}: not an sncm-bench result (format {doc.get('format')!r}, expected {RESULT_FORMAT!r})"
        )
    return doc


def _compare(argv: list[str]) -> int:
    p = ArgumentParser(prog="sncm-bench compare", description="Two results side by side, with differences.")
    p.add_argument("a", help="results.json of policy A")
    p.add_argument("b", help="results.json of policy B")
    p.add_argument("--out", type=Path, default=None, help="also write the comparison to this Markdown file")
    args = p.parse_args(argv)
    try:
        a, b = _load_result(args.a), _load_result(args.b)
        if (a["protocol"]["tasks"], a["protocol"]["conditions"]) != (
            b["protocol"]["tasks"],
            b["protocol"]["conditions"],
        ):
            print(
                "sncm-bench compare: note: the two results cover different tasks or conditions",
                file=sys.stderr,
            )
        text = compare(a, b)
    except (ValueError, KeyError) as exc:
        print(f"sncm-bench compare: error: {exc}", file=sys.stderr)
        return 2
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


def rebuild_result(folder: Path) -> dict:
    """``results.json``'s document with its summary recomputed from the episode records in ``folder``
    (``episodes.jsonl`` or ``episodes.jsonl.gz``). With a ``results.json`` there, its protocol picks
    the episodes (by id and fingerprint) and its run metadata is kept; without one, the protocol is
    read off the records (conditions, tasks and episodes per weather; seed unknown)."""
    rows = read_results(record_files.resolve(folder / EPISODES_FILE))
    if not rows:
        raise ValueError(f"{folder}: no episode records ({EPISODES_FILE}[.gz]) to rebuild from")
    doc_path = folder / RESULT_FILE
    if doc_path.exists():
        doc = _load_result(str(doc_path))
        proto = doc["protocol"]
        specs = build_episodes(
            Protocol(**{**proto, "tasks": tuple(proto["tasks"]), "conditions": tuple(proto["conditions"])})
        )
        picked = record_files.belonging_to(rows, specs)
        if not picked:
            raise ValueError(f"{folder}: none of the records belongs to the protocol of {doc_path.name}")
        doc = {**doc, "finished": len(picked)}
        rows = picked
    else:
        conditions = [c for c in ALL_CONDITION_NAMES if any(r["condition"] == c for r in rows)]
        tasks = [t for t in TASKS if any(r["task"] == t for r in rows)]
        proto = {
            "tasks": tasks,
            "conditions": conditions,
            "episodes": 1 + max(int(r["index"]) for r in rows),
            "seed": None,
            "nocrash": True if any(r["ended"] == "collision" for r in rows) else None,
        }
        doc = {
            "format": RESULT_FORMAT,
            "policy": {"name": rows[0]["policy"]},
            "protocol": proto,
            "episodes_total": None,
            "finished": len(rows),
            "wall_s": None,
        }
    doc["summary"] = summarise(rows, proto["conditions"], proto["tasks"])
    doc["rebuilt_from_records"] = record_files.resolve(folder / EPISODES_FILE).name
    return doc


def _report(argv: list[str]) -> int:
    p = ArgumentParser(
        prog="sncm-bench report",
        description="Rebuild a result's summary, report.md and PNGs from its episode records.",
    )
    p.add_argument(
        "result",
        help="a results folder (or its results.json): the summary is recomputed from its episodes.jsonl[.gz]",
    )
    p.add_argument("--out", type=Path, default=None, help="folder (default: the result's folder)")
    args = p.parse_args(argv)
    given = Path(args.result)
    folder = given if given.is_dir() else given.parent
    try:
        if record_files.resolve(folder / EPISODES_FILE).exists():
            doc = rebuild_result(folder)
        else:  # a summary committed before per-episode records were kept: redraw it as it is
            doc = _load_result(str(folder / RESULT_FILE))
            print(
                f"sncm-bench report: note: no {EPISODES_FILE} in {folder}: redrawing the stored summary",
                file=sys.stderr,
            )
    except (ValueError, SNCMError) as exc:
        print(f"sncm-bench report: error: {exc}", file=sys.stderr)
        return 2
    paths = write_outputs(doc, args.out or folder)
    print(markdown_report(doc))
    print("written: " + ", ".join(str(v) for v in paths.values()))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in SUBCOMMANDS:
        cmd, rest = argv[0], argv[1:]
        if cmd == "junctions":
            from sncm.evaluation.junction_bench import main as junctions

            return junctions(rest)
        if cmd == "nocrash":
            from sncm.evaluation.nocrash_cli import main as nocrash

            return nocrash(rest)
        if cmd == "monitor":
            from sncm.evaluation.monitor_cli import main as monitor

            return monitor(rest)
        return {"corl": _run, "run": _run, "compare": _compare, "report": _report}[cmd](rest)
    return _run(argv)


if __name__ == "__main__":
    sys.exit(main())
