"""The monitor evaluation's report: score the replayed cells (``monitor_cells``) and write the records,
the tables and the PNG.

    sncm-bench monitor report --run DIR [--panel-dir runs/panel]

``results.json`` (the parts' summaries, hours, live checks), ``cells.jsonl`` (one row a cell),
``passages.jsonl.gz`` (every scored passage) and ``report.md``; ``--from-records`` rebuilds the
tables and the PNG from ``cells.jsonl`` and ``results.json`` alone.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

from sncm import machine, provenance
from sncm.evaluation.monitor_cells import evaluate
from sncm.evaluation.monitor_panel import DEV, HELD_OUT
from sncm.evaluation.monitor_replay import read_jsonl
from sncm.evaluation.monitor_scoring import FAILING, HEALTHY, MAX_DELAY

RESULT_FILE, CELLS_FILE, PASSAGES_FILE, REPORT_FILE = (
    "results.json",
    "cells.jsonl",
    "passages.jsonl.gz",
    "report.md",
)
PLOT_FILE = "monitor_eval.png"


def _fmt(x, pct: bool = False) -> str:
    if x is None:
        return "–"
    if pct:
        return f"{100 * x:.0f} %"
    return f"{x:.3f}" if isinstance(x, float) else str(x)


def _ci(p: dict) -> str:
    ci = p.get("auroc_ci95")
    return "–" if ci is None else f"[{ci[0]:.3f}, {ci[1]:.3f}]"


def _summary_lines(res: dict) -> list[str]:
    lines = [
        "| part | cells | failing | healthy | grey | AUROC | failing flagged | miss rate | median delay [passages] | max delay | median delay [s] | healthy flagged |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, p in {**res["parts"], **res["by_stream"]}.items():
        if p["cells"]:
            lines.append(
                f"| {name} | {p['cells']} | {p['failing']} | {p['healthy']} | {p['grey']} | {_fmt(p['auroc'])} | "
                f"{p['failing_flagged']}/{p['failing']} | {_fmt(p['miss_rate'], True)} | {_fmt(p['median_delay_passages'])} | "
                f"{_fmt(p['max_delay_passages'])} | {_fmt(p['median_delay_s'])} | {p['healthy_flagged']}/{p['healthy']} |"
            )
    for name, p in res["parts"].items():
        if p["missed"] or p["false_flags"]:
            lines += [
                "",
                f"{name}: missed {', '.join(p['missed']) or 'none'}; healthy cells flagged {', '.join(p['false_flags']) or 'none'}.",
            ]
    return lines


def _honest_lines(res: dict) -> list[str]:
    """The design beside its baselines, with intervals, both delay counts and the inherited cells."""
    lines = [
        "",
        "## The design against two simple baselines, and delays over every passage",
        "",
        "AUROC with its stratified bootstrap 95 % interval (failing and healthy cells resampled apart). "
        "`heading_rule`: hand-set heading bands, no demonstrations, plus interrupted passages; `plain_share`: the "
        "share of passages unlike the reference or interrupted (see evaluation/monitor_scoring.py). Alarm rates "
        "over cells: TPR = failing cells detected within "
        f"{MAX_DELAY} passages, not inherited; FPR = healthy cells flagged. Delay over every passage = passages of "
        "the command that entered the window after the onset, up to the first 'not followed' (detected cells).",
        "",
        "| part | AUROC [95 % CI] | heading_rule | plain_share | TPR | FPR | inherited | median / max delay, own passages | median / max delay, every passage |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, p in res["parts"].items():
        if not p["cells"] or "baselines" not in p:
            continue
        b = p["baselines"]
        base = " | ".join(
            f"{_fmt(b[k]['auroc'])} {_ci({'auroc_ci95': b[k]['ci95']})}"
            for k in ("heading_rule", "plain_share")
        )
        lines.append(
            f"| {name} | {_fmt(p['auroc'])} {_ci(p)} | {base} | {_fmt(p['true_positive_rate'])} | "
            f"{_fmt(p['false_positive_rate'])} | {len(p['inherited'])} | {_fmt(p['median_delay_passages'])} / "
            f"{_fmt(p['max_delay_passages'])} | {_fmt(p['median_delay_all_passages'])} / {_fmt(p['max_delay_all_passages'])} |"
        )
    for name, p in res["parts"].items():
        if p.get("inherited"):
            lines += [
                "",
                f"{name}: inherited (already 'not followed' when the warm-up ended): {', '.join(p['inherited'])}.",
            ]
    return lines


def _cell_lines(res: dict) -> list[str]:
    lines = [
        "",
        "## Cells",
        "",
        "| cell | part | follow | truth | passages | unlike | interrupted | score | heading_rule | plain_share | verdict at end | delay [passages] | delay, every passage | delay [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in res["cells"]:
        every = "inherited" if c.get("inherited") else _fmt(c.get("delay_all_passages"))
        lines.append(
            f"| {c['cell']} | {c['part']} | {_fmt(c['follow'], True)} ({c['followed']}/{c['probes']}) | {c['truth']} | {c['passages']} | "
            f"{c['unlike']} | {c['interrupted']} | {_fmt(c['score'])} | {_fmt(c.get('heading_rule'))} | {_fmt(c.get('plain_share'))} | "
            f"{c['final_state']} | {_fmt(c['delay_passages'])} | {every} | {_fmt(c['delay_s'])} |"
        )
    return lines


def _fault_lines(res: dict) -> list[str]:
    faults = [c for c in res["cells"] if c["fault"] and c["stream"] == "junctions"]
    if not faults:
        return []
    lines = [
        "",
        "## Faults (after a healthy warm-up; delay from the onset)",
        "",
        "A command already 'not followed' at the onset (the base policy fails it) does not count as detecting the fault.",
        "",
        "| fault | part | follow (all probes) | first new 'not followed' on any command [passages / s] | verdicts at the end |",
        "|---|---|---|---|---|",
    ]
    for f in sorted({c["entry"] for c in faults}):
        cs = [c for c in faults if c["entry"] == f]
        k, n = sum(c["followed"] for c in cs), sum(c["probes"] for c in cs)
        d = cs[0]["any_command_delay"]
        ends = ", ".join(f"{c['command']} {c['final_state']}" for c in cs)
        when = "never" if d is None else f"{d['passages']} / {d['s']}"
        lines.append(
            f"| {f} | {cs[0]['part']} | {_fmt(k / n if n else None, True)} ({k}/{n}) | {when} | {ends} |"
        )
    return lines


def _hours_lines(res: dict) -> list[str]:
    if not res["hours"]:
        return []
    lines = [
        "",
        "## Healthy hours (time between false alarms)",
        "",
        "| entry | condition | simulated hours | passages | false alarms | hours between | alarms per command (follow) |",
        "|---|---|---|---|---|---|---|",
    ]
    for h in res["hours"]:
        per = "; ".join(f"{k} {v['alarms']} ({_fmt(v['follow'], True)})" for k, v in h["by_command"].items())
        between = (
            _fmt(h["hours_between_false_alarms"]) if h["false_alarms"] else "> " + str(h["simulated_hours"])
        )
        lines.append(
            f"| {h['entry']} | {h['condition']} | {h['simulated_hours']} | {h['passages']} | {h['false_alarms']} | {between} | {per} |"
        )
    return lines


def markdown(res: dict, meta: dict) -> str:
    agree = [c for c in res["live"] if c.get("available")]
    lines = [
        "# The monitor on real traffic",
        "",
        f"Machine: {meta['machine']}. Commit: {meta.get('commit', '?')}. Rebuilt from `{CELLS_FILE}` and "
        f"`{PASSAGES_FILE}` by `{meta['command']}`.",
        "",
        f"Cells are (entry, stream, condition, command); truth = the junction test's follow rate: failing "
        f"< {FAILING:.0%}, healthy >= {HEALTHY:.0%}. Score = the largest of: the share of the cell's passages "
        "unlike the demonstrations, the share interrupted (frozen, stalled, unfinished, stuck after), and for a turn "
        "how far its mean heading change ends short of the demonstrations' (0.5 = at the heading shift test's bound) "
        f"or, with the peak shift test on, 1 - 2 x the mean percentile of its turn peaks. A miss = a failing cell not flagged within {MAX_DELAY} passages.",
        "",
        *(
            []
            if "route_hints" not in res
            else [
                "Route hints: "
                + (
                    "as the clients sent them (a hinted junction passage is judged on its hint).",
                    "dropped: the traffic judged as if its clients had sent none (--no-route-hints).",
                )[not res["route_hints"]],
                "",
            ]
        ),
        *_summary_lines(res),
        *_honest_lines(res),
        *_cell_lines(res),
        *_fault_lines(res),
        *_hours_lines(res),
        "",
        f"Live check: the replay gives the live `/monitor` verdicts in {sum(c['agree'] for c in agree)} of {len(agree)} streams.",
    ]
    return "\n".join(lines) + "\n"


def plot(res: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    colors = {DEV: "tab:blue", HELD_OUT: "tab:orange"}
    for part, col in colors.items():
        cs = [
            c
            for c in res["cells"]
            if c["part"] == part and c["score"] is not None and c["follow"] is not None
        ]
        if cs:  # a part the report does not hold (--part): no legend entry for it
            axes[0].scatter(
                [c["follow"] for c in cs], [c["score"] for c in cs], c=col, label=part, alpha=0.7, s=18
            )
    for x in (FAILING, HEALTHY):
        axes[0].axvline(x, color="grey", lw=0.8, ls="--")
    axes[0].set_xlabel("follow rate (junction test)")
    axes[0].set_ylabel("monitor score (share of passages flagged)")
    axes[0].set_title("score against truth, per cell")
    axes[0].legend()
    for part, col in colors.items():
        d = [
            c["delay_passages"]
            for c in res["cells"]
            if c["part"] == part and c["truth"] == "failing" and c["flagged"]
        ]
        if d:
            axes[1].hist(d, bins=range(1, MAX_DELAY + 2), alpha=0.6, color=col, label=part)
    axes[1].axvline(10, color="grey", lw=0.8, ls="--")
    axes[1].set_xlabel("detection delay [passages of the command]")
    axes[1].set_ylabel("failing cells")
    axes[1].set_title("delay of the failing cells that were flagged")
    if axes[1].get_legend_handles_labels()[0]:  # no failing cell flagged: nothing to label
        axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def only_part(res: dict, part: str) -> dict:
    """The evaluation's result reduced to one part's cells."""
    cells = [c for c in res["cells"] if c["part"] == part]
    keep = {c["cell"] for c in cells}
    return {
        **res,
        "cells": cells,
        "records": [r for r in res["records"] if r["cell"] in keep],
        "parts": {part: res["parts"][part]},
        "by_stream": {k: v for k, v in res["by_stream"].items() if k.startswith(part)},
    }


def write_report(res: dict, dest: Path, command: list[str]) -> str:
    """The records, report.md and the PNG of an evaluation into ``dest``; returns the markdown."""
    dest.mkdir(parents=True, exist_ok=True)
    prov = provenance.describe(base=dest, command=command)
    meta = {
        "machine": machine.one_line(),
        "commit": prov["commit"],
        "command": " ".join(prov["command"]),
        "provenance": prov,
    }
    with (dest / CELLS_FILE).open("w") as f:
        for c in res["cells"]:
            f.write(json.dumps(c) + "\n")
    with gzip.open(dest / PASSAGES_FILE, "wt") as f:
        for r in res["records"]:
            f.write(json.dumps(r) + "\n")
    summary = {k: v for k, v in res.items() if k not in ("cells", "records")}
    (dest / RESULT_FILE).write_text(json.dumps({**meta, **summary}, indent=1))
    text = markdown(res, meta)
    (dest / REPORT_FILE).write_text(text)
    plot(res, dest / PLOT_FILE)
    return text


def rebuild(dest: Path) -> str:
    """report.md and the PNG from the records alone (cells.jsonl and results.json in ``dest``)."""
    saved = json.loads((dest / RESULT_FILE).read_text())
    res = {**saved, "cells": read_jsonl(dest / CELLS_FILE), "records": []}
    text = markdown(res, saved)
    (dest / REPORT_FILE).write_text(text)
    plot(res, dest / PLOT_FILE)
    return text


__all__ = ["evaluate", "markdown", "only_part", "plot", "rebuild", "write_report"]
