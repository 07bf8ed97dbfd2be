"""Benchmark metrics from finished episodes: success, completion, infractions, command mismatch.

Per cell (condition x task), and pooled by condition, by task and overall:

- ``success_pct``: episodes that reached the goal within the time budget [%];
- ``avg_completion``: mean share of the route done at the end (1 - remaining / initial route);
- ``km_per_infraction``: kilometres driven per infraction of each kind (``None`` when there was
  none: then ``km_driven`` is the lower bound), as CoRL2017's "average distance between
  infractions";
- ``mismatch_rate``: among T/X junction passages whose command named an exit (left, right,
  straight), the share where the car left by another exit, left onto the sidewalk or grass
  (``off_road``) or never left (``no_exit``: stall, time-out); ``confusion`` counts command x exit
  taken at T/X junctions (corners stay out; a ``follow_lane`` row is kept for passages without a
  turn command, which do not count in the rate). Exits are decided by the simulator's rule: the
  arm the car left by, if it left onto the road.
- ``coverage``: measured T/X passages with a turn command / T/X junctions on the routes planned at
  the start (below 1 when episodes end early or re-plan around junctions).
"""

from __future__ import annotations

from collections.abc import Iterable

INFRACTION_KINDS: tuple[str, ...] = (
    "collision_vehicle",
    "collision_pedestrian",
    "collision_other",
    "opposite_lane",
    "off_road",
)
INFRACTION_LABELS = {
    "collision_vehicle": "vehicle",
    "collision_pedestrian": "pedestrian",
    "collision_other": "static",
    "opposite_lane": "opposite lane",
    "off_road": "off road",
}
TURN_COMMANDS: tuple[str, ...] = ("left", "right", "straight")
CONFUSION_ROWS: tuple[str, ...] = (*TURN_COMMANDS, "follow_lane")
EXITS: tuple[str, ...] = ("left", "right", "straight", "u_turn", "off_road", "no_exit")


def infraction_counts(record: dict) -> dict[str, int]:
    """One episode's infractions by ``INFRACTION_KINDS``."""
    col, inf = record["collisions"], record["infractions"]
    return {
        "collision_vehicle": int(col.get("vehicle", 0)),
        "collision_pedestrian": int(col.get("pedestrian", 0)),
        "collision_other": int(col.get("other", 0)),
        "opposite_lane": int(inf.get("opposite_lane", 0)),
        "off_road": int(inf.get("off_road", 0)),
    }


def empty_confusion() -> dict[str, dict[str, int]]:
    return {c: dict.fromkeys(EXITS, 0) for c in CONFUSION_ROWS}


def confusion_of(records: Iterable[dict]) -> dict[str, dict[str, int]]:
    """Command at junction entry x exit taken, counted over every junction passage."""
    table = empty_confusion()
    for r in records:
        for j in r["junctions"]:
            if j["kind"] == "corner":
                continue
            if j["command"] in table and j["exit"] in table[j["command"]]:
                table[j["command"]][j["exit"]] += 1
    return table


def mismatch_of(confusion: dict[str, dict[str, int]]) -> tuple[int, int, float | None]:
    """(passages with a turn command, mismatched ones, rate or None when there were none)."""
    total = sum(sum(confusion[c].values()) for c in TURN_COMMANDS)
    wrong = sum(n for c in TURN_COMMANDS for e, n in confusion[c].items() if e != c)
    return total, wrong, (wrong / total if total else None)


def per_command_mismatch(confusion: dict[str, dict[str, int]]) -> dict[str, float | None]:
    """Mismatch rate for each turn command alone (None where it never came up)."""
    out = {}
    for c in TURN_COMMANDS:
        n = sum(confusion[c].values())
        out[c] = (n - confusion[c][c]) / n if n else None
    return out


def cell_metrics(records: list[dict]) -> dict:
    """Metrics of a group of episodes (see the module docstring)."""
    n = len(records)
    km = sum(float(r["distance_m"]) for r in records) / 1000.0
    counts = dict.fromkeys(INFRACTION_KINDS, 0)
    for r in records:
        for k, v in infraction_counts(r).items():
            counts[k] += v
    conf = confusion_of(records)
    total, wrong, rate = mismatch_of(conf)
    successes = sum(bool(r["success"]) for r in records)
    planned = [r["planned_junctions"] for r in records if r["planned_junctions"] is not None]
    return {
        "episodes": n,
        "successes": successes,
        "success_pct": 100.0 * successes / n if n else None,
        "avg_completion": sum(float(r["completion"]) for r in records) / n if n else None,
        "km_driven": km,
        "infractions": counts,
        "km_per_infraction": {k: (km / c if c else None) for k, c in counts.items()},
        "junctions_commanded": total,
        "mismatches": wrong,
        "mismatch_rate": rate,
        "mismatch_by_command": per_command_mismatch(conf),
        "planned_junctions": sum(planned) if planned else None,
        "coverage": total / sum(planned) if planned and sum(planned) else None,
        "confusion": conf,
        "episodes_per_s": n / s if (s := sum(float(r["wall_s"]) for r in records)) > 0 else None,
    }


def summarise(records: list[dict], conditions: Iterable[str], tasks: Iterable[str]) -> dict:
    """Cells (condition -> task -> metrics) plus pooled ``by_condition``, ``by_task`` and ``overall``.
    The records are taken in id order, so any order of the same records gives the same figures."""
    conditions, tasks = list(conditions), list(tasks)
    records = sorted(records, key=lambda r: r["id"])
    cells: dict[str, dict[str, dict]] = {}
    for c in conditions:
        cells[c] = {}
        for t in tasks:
            group = [r for r in records if r["condition"] == c and r["task"] == t]
            if group:
                cells[c][t] = cell_metrics(group)
    return {
        "cells": cells,
        "by_condition": {
            c: cell_metrics(g) for c in conditions if (g := [r for r in records if r["condition"] == c])
        },
        "by_task": {t: cell_metrics(g) for t in tasks if (g := [r for r in records if r["task"] == t])},
        "overall": cell_metrics(records),
        "cell_average": cell_average(cells),
    }


def cell_average(cells: dict[str, dict[str, dict]]) -> dict:
    """Success and completion averaged over condition x task cells (each cell weighs the same, as in
    the seed's Table 2), beside ``overall``'s pooled episodes (a condition with more weathers, or a
    task with more episodes, weighs more there)."""
    ms = [m for by_task in cells.values() for m in by_task.values() if m["episodes"]]
    if not ms:
        return {"cells": 0, "success_pct": None, "avg_completion": None}
    return {
        "cells": len(ms),
        "success_pct": sum(m["success_pct"] for m in ms) / len(ms),
        "avg_completion": sum(m["avg_completion"] for m in ms) / len(ms),
    }
