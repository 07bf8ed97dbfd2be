"""Benchmark reports: Markdown tables laid out like the seed's Table 3, PNGs, and ``compare``.

The seed's Table 3 has one row per method and, for each condition (training, new town, new
weather, new town & weather), one column per task T1..T4 with the success rate [%]. Markdown has
no merged header cells, so each column is named "condition T<k>". The other metrics are given as
condition x task tables below it, and the confusion matrix of command x exit taken.
"""

from __future__ import annotations

from pathlib import Path

from sncm.evaluation.metrics import CONFUSION_ROWS, EXITS, INFRACTION_KINDS, INFRACTION_LABELS, TURN_COMMANDS
from sncm.evaluation.protocol import TASK_LABELS, condition

TABLE3_ORDER = ("training", "new_town", "new_weather", "new_town_weather")  # the seed's column order
SHORT = {
    "training": "Training",
    "new_town": "New town",
    "new_weather": "New weather",
    "new_town_weather": "New town & weather",
}
TASK_SHORT = {"straight": "T1", "one_turn": "T2", "navigation": "T3", "navigation_dynamic": "T4"}


def _order(result: dict) -> tuple[list[str], list[str]]:
    proto = result["protocol"]
    conds = [c for c in TABLE3_ORDER if c in proto["conditions"]]
    tasks = [t for t in TASK_SHORT if t in proto["tasks"]]
    return conds, tasks


def _fmt(value: float | None, digits: int = 0, suffix: str = "") -> str:
    if value is None:
        return "–"
    return f"{value:.{digits}f}{suffix}"


def policy_name(result: dict) -> str:
    p = result.get("policy", {})
    return str(p.get("name") or p.get("kind") or "policy")


def table3(results: list[dict], metric: str = "success_pct", digits: int = 0) -> str:
    """One row per result (policy), columns condition x task, like the seed's Table 3."""
    conds, tasks = _order(results[0])
    head = ["Method", *[f"{SHORT[c]} {TASK_SHORT[t]}" for c in conds for t in tasks]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for res in results:
        cells = res["summary"]["cells"]
        vals = []
        for c in conds:
            for t in tasks:
                v = cells.get(c, {}).get(t, {}).get(metric)
                vals.append(
                    _fmt(None if v is None else (100 * v if metric == "mismatch_rate" else v), digits)
                )
        lines.append("| " + " | ".join([policy_name(res), *vals]) + " |")
    return "\n".join(lines)


def _cell(m: dict | None, metric: str) -> str:
    if not m:
        return "–"
    if metric == "success_pct":
        return f"{_fmt(m['success_pct'])} ({m['successes']}/{m['episodes']})"
    if metric == "avg_completion":
        return _fmt(None if m["avg_completion"] is None else 100 * m["avg_completion"], 0, " %")
    if metric == "mismatch_rate":
        rate = m["mismatch_rate"]
        return f"{_fmt(None if rate is None else 100 * rate, 1, ' %')} ({m['mismatches']}/{m['junctions_commanded']})"
    if metric.startswith("km_per:"):
        kind = metric.split(":", 1)[1]
        v = m["km_per_infraction"][kind]
        return f"> {m['km_driven']:.2f}" if v is None else f"{v:.2f}"
    raise ValueError(f"unknown metric {metric!r}")


def condition_task_table(result: dict, metric: str) -> str:
    """Rows: conditions (and all); columns: tasks (and all)."""
    conds, tasks = _order(result)
    s = result["summary"]
    head = ["Condition", *[TASK_LABELS[t] for t in tasks], "all tasks"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in conds:
        row = [_cell(s["cells"].get(c, {}).get(t), metric) for t in tasks]
        lines.append("| " + " | ".join([SHORT[c], *row, _cell(s["by_condition"].get(c), metric)]) + " |")
    row = [_cell(s["by_task"].get(t), metric) for t in tasks]
    lines.append("| " + " | ".join(["all conditions", *row, _cell(s["overall"], metric)]) + " |")
    return "\n".join(lines)


def confusion_table(confusion: dict[str, dict[str, int]]) -> str:
    head = ["command \\ exit taken", *EXITS, "passages", "mismatch"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in CONFUSION_ROWS:
        row = confusion[c]
        n = sum(row.values())
        if c in TURN_COMMANDS:
            mis = _fmt(100 * (n - row[c]) / n, 1, " %") if n else "–"
        else:
            mis = "(not counted)"
        lines.append("| " + " | ".join([c, *[str(row.get(e, 0)) for e in EXITS], str(n), mis]) + " |")
    return "\n".join(lines)


def _coverage_line(o: dict) -> str:
    cov, planned = o.get("coverage"), o.get("planned_junctions")
    if planned is None:
        return "Coverage: not recorded (results from before the coverage count)."
    return (
        f"Coverage: {o['junctions_commanded']} measured passages with a turn command / {planned} T/X junctions on "
        f"the routes planned at the start = {_fmt(None if cov is None else 100 * cov, 0, ' %')}."
    )


def _run_line(result: dict) -> str:
    if result.get("wall_s") is None:  # rebuilt from records alone: how they were run is not known
        return f"Episodes: {result['finished']} (rebuilt from the records alone; wall time not recorded)."
    return (
        f"Episodes: {result['finished']} of {result['episodes_total']}; wall time {result['wall_s']:.0f} s over "
        f"{result['workers']} worker process(es); {_fmt(result.get('episodes_per_s'), 3)} episodes/s, "
        f"{_fmt(result.get('steps_per_s'), 0)} simulation steps/s."
    )


def _average_line(s: dict) -> str:
    """Both averages: over cells (the seed's Table 2) and over pooled episodes, which differ when cells
    hold different numbers of episodes (the training condition has four weathers, the others two)."""
    o, avg = s["overall"], s.get("cell_average")
    pooled = f"{_fmt(o['success_pct'], 1)} % over the {o['episodes']} pooled episodes"
    if not avg or not avg.get("cells"):
        return f"Average success: {pooled}."
    return f"Average success: {_fmt(avg['success_pct'], 1)} % over the {avg['cells']} condition x task cells (each cell weighs the same, as the seed's Table 2); {pooled}."


def markdown_report(result: dict) -> str:
    """The whole report of one benchmark result."""
    s = result["summary"]
    proto = result["protocol"]
    o = s["overall"]
    conds = ", ".join(
        f"{c} ({condition(c).town}, weathers {', '.join(map(str, condition(c).weathers))})"
        for c in proto["conditions"]
    )
    parts = [
        f"# sncm-bench: {policy_name(result)}",
        "",
        f"Protocol: CoRL2017 on the embedded simulator; tasks {', '.join(proto['tasks'])}; conditions {conds}; "
        f"{_fmt(proto.get('episodes'))} episodes per task and weather, seed {_fmt(proto.get('seed'))}"
        + ("; NoCrash (a collision ends the episode)" if proto.get("nocrash") else "")
        + ".",
        _run_line(result),
        "",
        "## Success rate [%] (laid out like the seed's Table 3)",
        "",
        table3([result]),
        "",
        _average_line(s),
        "",
        "## Success rate (successes / episodes)",
        "",
        condition_task_table(result, "success_pct"),
        "",
        "## Average completion of the route",
        "",
        condition_task_table(result, "avg_completion"),
        "",
        "## Command mismatch rate (mismatched / junction passages with a turn command)",
        "",
        condition_task_table(result, "mismatch_rate"),
        "",
        "### Command x exit taken at T/X junctions, all episodes",
        "",
        "An exit is the arm the car left the junction area by, onto the road; `off_road`: it left onto the "
        "sidewalk or grass; `no_exit`: the episode ended inside the junction area. Corners are left out.",
        "",
        confusion_table(o["confusion"]),
        "",
        _coverage_line(o),
        "",
        f"## Kilometres per infraction, all episodes ({o['km_driven']:.2f} km driven; '> x': none in x km)",
        "",
        "| " + " | ".join(INFRACTION_LABELS[k] for k in INFRACTION_KINDS) + " |",
        "|" + "---|" * len(INFRACTION_KINDS),
        "| " + " | ".join(_cell(o, f"km_per:{k}") for k in INFRACTION_KINDS) + " |",
        "",
        "Per condition and task, collisions with vehicles:",
        "",
        condition_task_table(result, "km_per:collision_vehicle"),
        "",
        "Per condition and task, off-road infractions:",
        "",
        condition_task_table(result, "km_per:off_road"),
        "",
    ]
    return "\n".join(parts)


# -- PNGs ---------------------------------------------------------------------------------------
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_success(result: dict, path: str | Path) -> Path:
    """Grouped bars: success [%] and mismatch rate [%] by condition (groups) and task (bars)."""
    plt = _pyplot()
    conds, tasks = _order(result)
    cells = result["summary"]["cells"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    width = 0.8 / max(len(tasks), 1)
    for ax, metric, title in (
        (axes[0], "success_pct", "success [%]"),
        (axes[1], "mismatch_rate", "command mismatch [%]"),
    ):
        for k, t in enumerate(tasks):
            vals = []
            for c in conds:
                v = cells.get(c, {}).get(t, {}).get(metric)
                vals.append(float("nan") if v is None else (100 * v if metric == "mismatch_rate" else v))
            xs = [i + (k - (len(tasks) - 1) / 2) * width for i in range(len(conds))]
            bars = ax.bar(xs, vals, width, label=TASK_LABELS[t])
            ax.bar_label(bars, fmt="%.0f", fontsize=6, padding=1)
        ax.set_xticks(range(len(conds)), [SHORT[c].replace(" & ", " &\n") for c in conds])
        ax.set_ylim(0, 105)
        ax.set_title(title)
        ax.grid(axis="y", alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(tasks), fontsize=8)
    fig.suptitle(
        f"sncm-bench: {policy_name(result)} ({result['protocol']['episodes']} episodes per task and weather)"
    )
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_confusion(result: dict, path: str | Path) -> Path:
    """Heat maps of command x exit taken (row shares, counts written in), overall and per condition."""
    plt = _pyplot()
    import numpy as np

    conds, _ = _order(result)
    s = result["summary"]
    panels = [("all conditions", s["overall"]["confusion"])]
    panels += [(SHORT[c], s["by_condition"][c]["confusion"]) for c in conds if c in s["by_condition"]]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels), 3.6), squeeze=False)
    for ax, (title, conf) in zip(axes[0], panels, strict=True):
        counts = np.array([[conf[c].get(e, 0) for e in EXITS] for c in CONFUSION_ROWS], dtype=float)
        shares = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1)
        ax.imshow(shares, cmap="Blues", vmin=0, vmax=1)
        for i in range(len(CONFUSION_ROWS)):
            for j in range(len(EXITS)):
                ax.text(
                    j,
                    i,
                    f"{int(counts[i, j])}",
                    ha="center",
                    va="center",
                    color="white" if shares[i, j] > 0.6 else "black",
                    fontsize=9,
                )
        ax.set_xticks(range(len(EXITS)), EXITS, rotation=30)
        ax.set_yticks(range(len(CONFUSION_ROWS)), CONFUSION_ROWS)
        ax.set_xlabel("exit taken")
        ax.set_title(title, fontsize=10)
    axes[0][0].set_ylabel("command at the junction")
    fig.suptitle(f"command x exit taken: {policy_name(result)} (colour = row share)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# -- compare ------------------------------------------------------------------------------------
def _num(m: dict | None, metric: str) -> float | None:
    if not m:
        return None
    v = m.get(metric)
    return None if v is None else (100 * v if metric in ("mismatch_rate", "avg_completion") else v)


def compare(a: dict, b: dict) -> str:
    """Two results side by side: Table 3 rows, then each metric per cell as A, B and B - A."""
    conds, tasks = _order(a)
    out = ["## Success rate [%] (Table 3 layout)", "", table3([a, b]), ""]
    na, nb = policy_name(a), policy_name(b)
    for metric, title in (
        ("success_pct", "success [%]"),
        ("avg_completion", "completion [%]"),
        ("mismatch_rate", "command mismatch [%]"),
    ):
        out += [
            f"## {title}: {na} (A) vs {nb} (B)",
            "",
            "| Condition | Task | A | B | B - A |",
            "|---|---|---|---|---|",
        ]
        for c in [*conds, "all"]:
            for t in [*tasks, "all"]:
                if c == "all" and t == "all":
                    ma, mb = a["summary"]["overall"], b["summary"]["overall"]
                elif c == "all":
                    ma, mb = a["summary"]["by_task"].get(t), b["summary"]["by_task"].get(t)
                elif t == "all":
                    ma, mb = a["summary"]["by_condition"].get(c), b["summary"]["by_condition"].get(c)
                else:
                    ma, mb = a["summary"]["cells"].get(c, {}).get(t), b["summary"]["cells"].get(c, {}).get(t)
                va, vb = _num(ma, metric), _num(mb, metric)
                diff = None if va is None or vb is None else vb - va
                sign = "+" if diff is not None and diff > 0 else ""
                label_c = SHORT.get(c, "all conditions")
                label_t = TASK_SHORT.get(t, "all tasks")
                out.append(
                    f"| {label_c} | {label_t} | {_fmt(va, 1)} | {_fmt(vb, 1)} | {sign}{_fmt(diff, 1)} |"
                )
        out.append("")
    return "\n".join(out)
