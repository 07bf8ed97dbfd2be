"""``sncm-bench junctions``: the junction test (``sncm.evaluation.junctions``) as a command.

    sncm-bench junctions --policy expert --out runs/junctions/expert
    sncm-bench junctions --bundle runs/demo/bundle --out runs/junctions/demo --conditions training
    sncm-bench junctions --policy straight --out runs/junctions/straight       # scripted reference
    sncm-bench junctions report runs/junctions/demo     # rebuild the summary and tables from probes.jsonl

``--out DIR`` receives ``probes.jsonl`` (one line per finished probe; the same command again
resumes, refusing probes run with other settings), ``junctions.json`` (format
``sncm-junctions/1``, with a ``provenance`` block: commit, command, packages, the bundle's sha256),
``junctions.md`` and ``junctions.png``. ``report`` recomputes all three from the probe records.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from sncm import machine, provenance
from sncm.cli import ArgumentParser
from sncm.clients.errors import ActClientError
from sncm.errors import SNCMError
from sncm.evaluation import records as record_files
from sncm.evaluation.bench import (
    _csv,
    add_agent_args,
    add_source_args,
    add_workers_args,
    drive_source,
    report_command,
    run_key,
    workers_from,
    workers_label,
)
from sncm.evaluation.junctions import (
    ALL_KINDS,
    DEFAULT_CONDITIONS,
    EXIT_COLUMNS,
    KIND_LABELS,
    PROBE_COMMANDS,
    build_probes,
    run_probe,
    summarise_probes,
)
from sncm.evaluation.protocol import ALL_CONDITION_NAMES, condition
from sncm.evaluation.records import ProbeRecord
from sncm.evaluation.runner import DriverSpec, read_results, run_episodes
from sncm.evaluation.scripted import SCRIPTED

JUNCTION_FORMAT = "sncm-junctions/1"
PROBES_FILE, RESULT_FILE, REPORT_FILE, PNG_FILE = (
    "probes.jsonl",
    "junctions.json",
    "junctions.md",
    "junctions.png",
)


def int_list(text: str) -> tuple[int, ...]:
    """A comma list of whole numbers (weather ids), for argparse: a clear error otherwise."""
    try:
        return tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers, got {text!r}") from None


def junction_test(
    spec: DriverSpec,
    out: Path,
    *,
    conditions=DEFAULT_CONDITIONS,
    weathers=None,
    kinds=ALL_KINDS,
    info: dict | None = None,
    workers: int = 2,
    restart: bool = False,
    progress: bool = True,
    inputs: dict | None = None,
    command: list[str] | None = None,
    max_probes: int | None = None,
) -> dict:
    """Run (or resume) the junction test with ``spec``; writes and returns ``junctions.json``'s document.
    ``inputs``: named files behind the run (the bundle) for the provenance block."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / PROBES_FILE
    if restart and path.exists():
        path.unlink()
    probes = build_probes(tuple(conditions), None if weathers is None else tuple(weathers), tuple(kinds))
    if not probes:
        raise ValueError("no probes: the chosen conditions and weathers do not overlap")
    if max_probes is not None:  # a smoke run: the first N probes (the report says N of the total)
        probes = probes[:max_probes]
    key = run_key(spec, info, test="junctions", script=spec.script)
    prov = provenance.describe(base=out, command=command, inputs=inputs)  # the code as the run starts
    t0 = time.perf_counter()
    records, stats = run_episodes(
        probes,
        spec,
        policy=spec.name,
        results_path=path,
        workers=workers,
        progress=progress,
        run_key=key,
        episode_fn=run_probe,
        kind=ProbeRecord,
        desc="junctions",
    )
    result = {
        "format": JUNCTION_FORMAT,
        "created_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": machine.describe(),
        "provenance": {**prov, "wall_s": round(time.perf_counter() - t0, 2)},
        "policy": {
            **(info or {"kind": spec.kind}),
            "name": spec.name,
            **({"bundle": provenance.local_path(info["bundle"], out)} if info and info.get("bundle") else {}),
        },
        "conditions": list(conditions),
        "weathers": None if weathers is None else list(weathers),
        "kinds": list(kinds),
        "post_process": spec.post.to_dict() if spec.kind == "http" else None,
        "probes_total": len(probes),
        "finished": len(records),
        "resumed": stats.resumed,
        "workers": workers_label(workers),
        "wall_s": round(time.perf_counter() - t0, 2),
        "summary": summarise_probes(records),
    }
    write_outputs(result, out)
    return result


def write_outputs(result: dict, out: Path) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / RESULT_FILE, "markdown": out / REPORT_FILE, "png": out / PNG_FILE}
    paths["json"].write_text(json.dumps(result, indent=1))
    paths["markdown"].write_text(markdown(result))
    plot(result, paths["png"])
    return paths


def _rate(m: dict | None) -> str:
    if not m or not m["probes"]:
        return "–"
    lo, hi = m["follow_ci95"]
    return f"{100 * m['follow_rate']:.0f} [{100 * lo:.0f}–{100 * hi:.0f}] ({m['followed']}/{m['probes']})"


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return [
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
        *("| " + " | ".join(r) + " |" for r in rows),
    ]


def _kinds(summary: dict) -> list[str]:
    """The junction kinds the probes met (the grid's four in the grid towns), in ``ALL_KINDS`` order."""
    return [k for k in ALL_KINDS if k in summary["all"]["by_kind"]]


def markdown(result: dict) -> str:
    s = result["summary"]
    name = result["policy"].get("name", "policy")
    conds = ", ".join(
        f"{c} ({condition(c).town}, weathers {', '.join(map(str, condition(c).weathers))})"
        for c in result["conditions"]
    )
    lines = [
        f"# Junction test: {name}",
        "",
        f"Every junction approach (X from each arm, T from its stem and each side, corners from both roads) with each "
        f"command the junction allows; start 40 m before the junction at the expert's speed there, no traffic, end "
        f"25 m past it. Conditions: {conds}"
        + (f"; weathers limited to {result['weathers']}" if result.get("weathers") else "")
        + ".",
        (
            f"Probes: {result['finished']} of {result['probes_total']}; wall time {result['wall_s']:.0f} s over "
            f"{result['workers']} worker process(es)"
            + (f"; {result['resumed']} probes resumed from an earlier run" if result.get("resumed") else "")
            + "."
            if result.get("wall_s") is not None
            else f"Probes: {result['finished']} (rebuilt from the records alone; wall time not recorded)."
        ),
        "",
        "Command following [%] with the 95 % Wilson interval and (followed / probes).",
        "",
        "## Per condition and command",
        "",
    ]
    rows = []
    for c, block in [*s["by_condition"].items(), ("all", s["all"])]:
        rows.append(
            [
                c,
                *[_rate(block["by_command"].get(k)) for k in PROBE_COMMANDS],
                _rate(block["turns"]),
                f"{100 * block['overall']['lane_kept_rate']:.0f} %",
            ]
        )
    lines += _table(["condition", *PROBE_COMMANDS, "turn commands", "lane kept"], rows)
    lines += ["", "## Per command and junction kind, all conditions", ""]
    rows = []
    kinds = _kinds(s)
    for c in PROBE_COMMANDS:
        cells = [_rate(s["all"]["by_command_kind"].get(f"{c}/{k}")) for k in kinds]
        if any(x != "–" for x in cells):
            rows.append([c, *cells])
    lines += _table(["command", *[KIND_LABELS[k] for k in kinds]], rows)
    if "by_command_angle" in s["all"]:
        lines += [
            "",
            "## Per command and turn angle, all conditions",
            "",
            "|heading change| from the entry lane to the exit lane (CARLA's rule: under 35° is `straight`); "
            "roundabout exits apart.",
            "",
        ]
        lines += _table(
            ["where", "command", "angle", "followed"],
            [
                [*(k.split("/") if k.startswith("roundabout/") else ["junction", *k.split("/")]), _rate(m)]
                for k, m in s["all"]["by_command_angle"].items()
            ],
        )
    lines += [
        "",
        "## Command x exit taken, all conditions",
        "",
        "`off_road`: left the junction onto the sidewalk or grass, or off the road 25 m later (no arm); "
        "`no_exit`: never left the junction area (stall, collision, time-out).",
        "",
    ]
    conf = s["all"]["confusion"]
    lines += _table(
        ["command \\ exit", *EXIT_COLUMNS, "probes"],
        [[c, *[str(row[e]) for e in EXIT_COLUMNS], str(sum(row.values()))] for c, row in conf.items()],
    )
    return "\n".join(lines) + "\n"


def plot(result: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    s = result["summary"]["all"]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 4.6), gridspec_kw={"width_ratios": [1.5, 1]})
    kinds = _kinds(result["summary"])
    width = 0.8 / len(kinds)
    for i, k in enumerate(kinds):
        xs, ys, err = [], [], [[], []]
        for j, c in enumerate(PROBE_COMMANDS):
            m = s["by_command_kind"].get(f"{c}/{k}")
            if not m:
                continue
            lo, hi = m["follow_ci95"]
            xs.append(j + (i - (len(kinds) - 1) / 2) * width)
            ys.append(100 * m["follow_rate"])
            err[0].append(max(0.0, 100 * (m["follow_rate"] - lo)))
            err[1].append(max(0.0, 100 * (hi - m["follow_rate"])))
        if xs:
            ax.bar(xs, ys, width, yerr=err, capsize=3, label=KIND_LABELS[k])
    ax.set_xticks(range(len(PROBE_COMMANDS)), PROBE_COMMANDS)
    ax.set_ylim(0, 105)
    ax.set_ylabel("command followed [%] (95 % interval)")
    ax.set_title(f"junction test: {result['policy'].get('name', 'policy')}")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=len(kinds), frameon=False)
    rows = [c for c in PROBE_COMMANDS if c in s["confusion"]]
    counts = np.array([[s["confusion"][c][e] for e in EXIT_COLUMNS] for c in rows], dtype=float)
    share = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1)
    ax2.imshow(share, cmap="Blues", vmin=0, vmax=1)
    for i in range(len(rows)):
        for j in range(len(EXIT_COLUMNS)):
            ax2.text(
                j,
                i,
                str(int(counts[i, j])),
                ha="center",
                va="center",
                color="white" if share[i, j] > 0.6 else "black",
            )
    ax2.set_xticks(range(len(EXIT_COLUMNS)), EXIT_COLUMNS, rotation=30)
    ax2.set_yticks(range(len(rows)), rows)
    ax2.set_xlabel("exit taken")
    ax2.set_ylabel("command")
    ax2.set_title("command x exit (all probes)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog="sncm-bench junctions",
        description="The junction test: command following at "
        "every junction approach, each allowed command, over /act or with a reference driver.",
    )
    add_source_args(p, ("expert", *SCRIPTED), "the expert or a scripted reference driver")
    p.add_argument(
        "--out", type=Path, required=True, help="output folder (probes.jsonl, junctions.json/.md/.png)"
    )
    p.add_argument("--name", default=None, help="policy name in the report")
    p.add_argument(
        "--conditions",
        type=_csv(ALL_CONDITION_NAMES),
        default=",".join(DEFAULT_CONDITIONS),
        help=f"comma list of {', '.join(ALL_CONDITION_NAMES)} (their towns and weathers)",
    )
    p.add_argument(
        "--weathers",
        type=int_list,
        default=None,
        help="comma list of weather ids to keep (default: all of each condition)",
    )
    p.add_argument(
        "--max-probes", type=int, default=None, help="only the first N probes (a smoke run, not a result)"
    )
    add_workers_args(p, "probe")
    p.add_argument("--restart", action="store_true", help="discard the probes already in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_agent_args(p.add_argument_group("the agent (served policies)"))
    return p


def rebuild_result(folder: Path) -> dict:
    """``junctions.json``'s document with its summary recomputed from ``probes.jsonl[.gz]`` in
    ``folder``. With a ``junctions.json`` there, its conditions, weathers and kinds pick the probes (by
    id and fingerprint) and its run metadata is kept; without one, they are read off the records."""
    rows = read_results(record_files.resolve(folder / PROBES_FILE), ProbeRecord)
    if not rows:
        raise ValueError(f"{folder}: no probe records ({PROBES_FILE}[.gz]) to rebuild from")
    doc_path = folder / RESULT_FILE
    if doc_path.exists():
        try:
            doc = json.loads(doc_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{doc_path}: cannot read ({exc})") from None
        if doc.get("format") != JUNCTION_FORMAT:
            raise ValueError(f"{doc_path}: not a junction-test result (format {doc.get('format')!r})")
        probes = build_probes(
            tuple(doc["conditions"]),
            None if doc.get("weathers") is None else tuple(doc["weathers"]),
            tuple(doc["kinds"]),
        )
        rows = record_files.belonging_to(rows, probes)
        if not rows:
            raise ValueError(f"{folder}: none of the records belongs to the probes of {doc_path.name}")
    else:
        conds = [c for c in ALL_CONDITION_NAMES if any(r["condition"] == c for r in rows)]
        doc = {
            "format": JUNCTION_FORMAT,
            "policy": {"name": rows[0]["policy"]},
            "conditions": conds,
            "weathers": sorted({int(r["weather"]) for r in rows}),
            "kinds": [k for k in ALL_KINDS if any(r["kind"] == k for r in rows)],
            "probes_total": None,
            "resumed": 0,
            "workers": None,
            "wall_s": None,
        }
    doc = {**doc, "finished": len(rows), "summary": summarise_probes(rows)}
    doc["rebuilt_from_records"] = record_files.resolve(folder / PROBES_FILE).name
    return doc


def report_main(argv: list[str]) -> int:
    p = ArgumentParser(
        prog="sncm-bench junctions report",
        description="Rebuild a junction test's summary, junctions.md and PNG from its probe records.",
    )
    p.add_argument("folder", type=Path, help="the test's folder (probes.jsonl[.gz], junctions.json if kept)")
    p.add_argument("--out", type=Path, default=None, help="folder to write to (default: the test's folder)")
    args = p.parse_args(argv)
    return report_command(
        "sncm-bench junctions report", rebuild_result, write_outputs, markdown, args.folder, args.out
    )


def main(argv: list[str]) -> int:
    if argv and argv[0] == "report":
        return report_main(argv[1:])
    args = parser().parse_args(argv)
    try:
        common = {
            "conditions": args.conditions,
            "weathers": args.weathers or None,
            "workers": workers_from(args),
            "restart": args.restart,
            "progress": not args.no_progress,
            "command": ["sncm-bench", "junctions", *argv],
            "max_probes": args.max_probes,
        }
        result = drive_source(args, lambda spec, **kw: junction_test(spec, args.out, **kw, **common))
    except (SNCMError, ActClientError, ValueError, RuntimeError) as exc:
        print(f"sncm-bench junctions: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"sncm-bench junctions: interrupted; finished probes are in {args.out / PROBES_FILE} (run again to resume)",
            file=sys.stderr,
        )
        return 130
    print(markdown(result))
    print(f"written: {args.out / RESULT_FILE}, {args.out / REPORT_FILE}, {args.out / PNG_FILE}")
    return 0
