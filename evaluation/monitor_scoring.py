"""Scoring the monitor's cells: the design's score, the two simple baselines beside it, and a part's
summary (AUROC with its bootstrap interval, the alarm's rates over cells, both delay counts).

A cell's **score** is the largest of: the share of its passages unlike the demonstrations, the share
interrupted, with the combined signal the share unlike or interrupted, and for a turn command how far
its mean heading change ends short of the demonstrations' (0.5 = at the heading shift test's bound)
or, with the peak shift test on, 1 - 2 x the mean percentile of its turn peaks.

The **baselines**, scored on the same passages (set once from the grid world's 90-degree geometry,
2026-12-22, before any of their figures; never tuned):

- ``heading_rule``: no demonstrations at all. A judged passage is wrong when its implied heading change
  is not what its command's geometry gives — left >= +45 deg, right <= -45 deg, straight within
  +-45 deg, follow_lane within +-22.5 deg of a lane or beyond +-67.5 deg (a corner) — and the score
  is the share of passages wrong or interrupted;
- ``plain_share``: the share of passages unlike the reference or interrupted, with no alarm rule.
"""

from __future__ import annotations

import numpy as np

from sncm.commands import COMMAND_NAMES
from sncm.monitor import N_PEAKS, MonitorReference, PassageRules, toward, turn_percentile
from sncm.stats import auroc, auroc_interval

FAILING, HEALTHY = 0.80, 0.95  # follow-rate bounds of the two classes
MAX_DELAY = 30  # passages: a failing cell flagged later than this (or never) is a miss
# the heading rule's bands [deg] (see the module doc)
HEADING_RULE = {"left": (45.0, None), "right": (None, -45.0), "straight": (-45.0, 45.0)}
LANE_BAND, CORNER_BAND = 22.5, 67.5
SCORES = ("score", "heading_rule", "plain_share")  # the design and the two baselines


def rules_of(reference: MonitorReference | None) -> PassageRules:
    """The passage rules a replay ran with: the reference's, or the defaults without one."""
    return reference.rules if reference is not None else PassageRules()


def truth_class(rate: float | None) -> str:
    if rate is None:
        return "unknown"
    return "failing" if rate < FAILING else "healthy" if rate >= HEALTHY else "grey"


def interrupted(p: dict) -> bool:
    """A passage record frozen, stalled, unfinished or stuck after (``Judgement.interrupted``)."""
    return bool(p["frozen"] or p["stalled"] or p["unfinished"] or p.get("stuck_after", False))


def heading_wrong(command: str, yaw: float) -> bool:
    """The heading rule: is a judged passage's heading change [deg] not its command's geometry?"""
    if command == "follow_lane":
        return LANE_BAND < abs(yaw) < CORNER_BAND
    lo, hi = HEADING_RULE[command]
    return (lo is not None and yaw < lo) or (hi is not None and yaw > hi)


def _framed(passages: list[dict], min_frames: int) -> list[dict]:
    return [p for p in passages if p["frames"] >= min_frames]


def heading_rule_score(passages: list[dict], min_frames: int) -> float | None:
    framed = _framed(passages, min_frames)
    if not framed:
        return None
    wrong = [
        interrupted(p)
        or (
            p["kind"] == "judged"
            and len(p["features"]) > N_PEAKS
            and heading_wrong(p["command"], p["features"][N_PEAKS])
        )
        for p in framed
    ]
    return round(sum(wrong) / len(framed), 4)


def plain_share_score(passages: list[dict], min_frames: int) -> float | None:
    framed = _framed(passages, min_frames)
    if not framed:
        return None
    return round(sum(p["unlike"] or interrupted(p) for p in framed) / len(framed), 4)


def score(passages: list[dict], reference: MonitorReference | None) -> float | None:
    """The design's score of a cell (see the module doc); None when nothing was judged."""
    min_frames = rules_of(reference).min_frames
    judged = [p for p in passages if p["kind"] == "judged"]
    framed = _framed(passages, min_frames)
    if not judged and not framed:
        return None
    unlike = sum(p["unlike"] for p in judged) / len(judged) if judged else 0.0
    stops = sum(interrupted(p) for p in framed) / len(framed) if framed else 0.0
    pcts = _turn_pcts(passages, reference)
    shift = max(0.0, 1 - 2 * float(np.mean(pcts))) if pcts else 0.0
    combined = reference is not None and reference.config.combined
    either = sum(p["unlike"] or interrupted(p) for p in framed) / len(framed) if framed and combined else 0.0
    return round(max(unlike, stops, shift, _turn_short(passages, reference) or 0.0, either), 4)


def _turn_short(passages: list[dict], reference: MonitorReference | None) -> float | None:
    """For a turn command with the heading shift test on: the mean heading change toward the command
    short of the demonstrations' mean, over twice the test's bound, in [0, 1] (0.5 = at the bound)."""
    if not passages or reference is None:
        return None
    bound = reference.config.shift_yaw_share
    cmd = passages[0]["command"]
    mean = reference.commands[cmd].turn_yaw_mean
    turns = [
        p["features"][N_PEAKS] for p in passages if p["kind"] == "judged" and len(p["features"]) > N_PEAKS
    ]
    if bound <= 0 or mean is None or not turns:
        return None
    short = mean - float(np.mean(toward(COMMAND_NAMES.index(cmd), np.asarray(turns))))
    return min(1.0, max(0.0, short / (2 * bound * abs(mean))))


def _turn_pcts(passages: list[dict], reference: MonitorReference | None) -> list[float] | None:
    if not passages or reference is None or reference.config.shift_bound <= 0:
        return None  # the peak shift test is off: its percentiles are no part of the verdict, nor the score
    cmd = passages[0]["command"]
    q = reference.commands[cmd].turn_quantiles
    if q is None:
        return None
    ci, qs = COMMAND_NAMES.index(cmd), np.asarray(q)
    return [turn_percentile(ci, tuple(p["features"]), qs) for p in passages if p["kind"] == "judged"] or None


def _auroc_with_interval(failing: list[dict], healthy: list[dict], key: str) -> dict:
    pos = [c[key] for c in failing if c.get(key) is not None]
    neg = [c[key] for c in healthy if c.get(key) is not None]
    ci = auroc_interval(pos, neg)
    return {"auroc": auroc(pos, neg), "ci95": None if ci is None else [round(ci[0], 4), round(ci[1], 4)]}


def _delays(failing: list[dict]) -> dict:
    """Delays of the flagged failing cells in the cell's own passages (as the first reports counted
    them, inherited cells included), and of the detected ones (inherited left out) in every passage
    of the command that entered the window."""
    own = [c["delay_passages"] for c in failing if c["flagged"]]
    every = [c["delay_all_passages"] for c in failing if c["detected"]]
    return {
        "median_delay_passages": None if not own else float(np.median(own)),
        "max_delay_passages": None if not own else int(max(own)),
        "median_delay_s": None
        if not own
        else float(np.median([c["delay_s"] for c in failing if c["flagged"]])),
        "median_delay_all_passages": None if not every else float(np.median(every)),
        "max_delay_all_passages": None if not every else int(max(every)),
    }


def part_summary(cells: list[dict]) -> dict:
    """AUROC (the design's and the baselines', with intervals), misses and delays of failing cells,
    false verdicts on healthy cells, and the alarm's true- and false-positive rates over cells."""
    scored = [c for c in cells if c["score"] is not None]
    failing = [c for c in scored if c["truth"] == "failing"]
    healthy = [c for c in scored if c["truth"] == "healthy"]
    within = [c for c in failing if c["flagged"] and c["delay_passages"] <= MAX_DELAY]
    detected = [c for c in failing if c["detected"] and c["delay_passages"] <= MAX_DELAY]
    design = _auroc_with_interval(failing, healthy, "score")
    return {
        "cells": len(cells),
        "failing": len(failing),
        "healthy": len(healthy),
        "grey": sum(c["truth"] == "grey" for c in scored),
        "auroc": design["auroc"],
        "auroc_ci95": design["ci95"],
        "baselines": {k: _auroc_with_interval(failing, healthy, k) for k in SCORES[1:]},
        "failing_flagged": sum(c["flagged"] for c in failing),
        "failing_detected": len(detected),
        "inherited": [c["cell"] for c in scored if c["inherited"]],
        "true_positive_rate": None if not failing else round(len(detected) / len(failing), 4),
        "false_positive_rate": None
        if not healthy
        else round(sum(c["flagged"] for c in healthy) / len(healthy), 4),
        "miss_rate": None if not failing else round(1 - len(within) / len(failing), 4),
        **_delays(failing),
        "healthy_flagged": sum(c["flagged"] for c in healthy),
        "missed": [c["cell"] for c in failing if not (c["flagged"] and c["delay_passages"] <= MAX_DELAY)],
        "false_flags": [c["cell"] for c in healthy if c["flagged"]],
    }
