"""The monitor evaluation's cells: per (entry, stream, condition, command), the replayed passages and
what the monitor said of them, against the junction test's truth.

- **per cell**, from a fresh monitor fed only that condition's traffic (a fault cell: the warm-up
  first, delay from the fault's onset): every passage with the verdict after it; the cell's score and
  the baselines' (``monitor_scoring``), its final verdict, and its **delay**, counted two ways: in the
  cell's own passages (its probes' passages of its command) and in every passage of the command that
  entered the window after the onset. A cell whose command was already "not followed" when the
  warm-up ended is **inherited**: flagged, but not a detection;
- the **truth** of a cell is the junction test: the share of the cell's probes whose exit was the
  commanded one (a CoRL cell takes its entry's junction figure in the same condition);
- **hours** streams: every alarm over the simulated time (the command's windows start again after
  it, as after an operator's acknowledgement): the time between false alarms;
- a **live check**: the whole stream replayed as the service saw it gives, at the stream's end, the
  verdicts the live ``/monitor`` reported (``monitor_<stream>.json``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from sncm.commands import COMMAND_NAMES
from sncm.evaluation.monitor_panel import DEV, HELD_OUT, SPLIT, PanelEntry
from sncm.evaluation.monitor_replay import GAP_S, Fed, read_jsonl, replay, served_reference, traffic_rows
from sncm.evaluation.monitor_scoring import (
    heading_rule_score,
    interrupted,
    part_summary,
    plain_share_score,
    rules_of,
    score,
    truth_class,
)
from sncm.monitor import MonitorReference


def follow_rates(probes: list[dict]) -> dict[tuple[str, str], tuple[int, int]]:
    """(condition, command) -> (followed, probes)."""
    out: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0])
    for r in probes:
        k = (r["condition"], r["command"])
        out[k][0] += bool(r["followed"])
        out[k][1] += 1
    return {k: (v[0], v[1]) for k, v in out.items()}


def _state_before(passages: list[dict], agents: set[str], cmd: str) -> str | None:
    """The command's verdict at the end of the warm-up (None without one)."""
    last = None
    for p in passages:
        if p["agent"] in agents:
            break
        if p["command"] == cmd:
            last = p["state"]
    return last


def _first_flag(passages: list[dict]) -> int | None:
    return next((i for i, p in enumerate(passages) if p["state"] == "not_followed"), None)


def _frames_s(passages: list[dict], frame_s: float) -> float:
    return round(sum(p["frames"] for p in passages) * frame_s, 1)


class _Condition:
    """One condition of one stream, replayed: its passages after the onset and the warm-up's states."""

    def __init__(
        self, rows: list[Fed], warmup: list[Fed], agents: set[str], reference: MonitorReference | None
    ):
        self.agents = agents
        self.reference = reference
        rules = rules_of(reference)
        self.frame_s, self.min_frames = rules.frame_s, rules.min_frames
        self.passages, _ = replay(warmup + rows, reference)
        self.after = [p for p in self.passages if p["agent"] in agents]
        self.flagged_before = {
            c for c in COMMAND_NAMES if _state_before(self.passages, agents, c) == "not_followed"
        }

    def any_command_delay(self) -> dict | None:
        """The first "not followed" after the onset on a command not flagged at the onset."""
        first = next(
            (
                i
                for i, p in enumerate(self.after)
                if p["state"] == "not_followed" and p["command"] not in self.flagged_before
            ),
            None,
        )
        if first is None:
            return None
        return {"passages": first + 1, "s": _frames_s(self.after[: first + 1], self.frame_s)}

    def every_passage_delay(self, cmd: str) -> int | None:
        """Passages of ``cmd`` that entered a window after the onset, up to its first "not followed"."""
        entered = [
            p
            for p in self.after
            if p["command"] == cmd and (p["kind"] == "judged" or p["frames"] >= self.min_frames)
        ]
        hit = _first_flag(entered)
        return None if hit is None else hit + 1


def _cell(
    entry: PanelEntry,
    stream: str,
    cond: str,
    cmd: str,
    ps: list[dict],
    run: _Condition,
    rates: dict,
    split: int,
) -> dict:
    hit = _first_flag(ps)
    k, total = rates.get((cond, cmd), (0, 0))
    rate = k / total if total else None
    warm_state = _state_before(run.passages, run.agents, cmd)
    inherited = warm_state == "not_followed"
    return {
        "cell": f"{entry.name}/{stream}/{cond}/{cmd}",
        "entry": entry.name,
        "bundle": entry.bundle,
        "fault": entry.fault,
        "stream": stream,
        "condition": cond,
        "command": cmd,
        "part": entry.part_of(cond, *split) if isinstance(split, tuple) else entry.part_of(cond, split),
        "follow": None if rate is None else round(rate, 4),
        "followed": k,
        "probes": total,
        "truth": truth_class(rate),
        "passages": len(ps),
        "judged": sum(p["kind"] == "judged" for p in ps),
        "unlike": sum(p["unlike"] for p in ps),
        "interrupted": sum(interrupted(p) for p in ps),
        "score": score(ps, run.reference),
        "final_state": ps[-1]["state"],
        "flagged": hit is not None,
        "delay_passages": None if hit is None else hit + 1,
        # simulated seconds of this command's passages from the onset to the detection
        "delay_s": None if hit is None else _frames_s(ps[: hit + 1], run.frame_s),
        "warmup_passages": sum(p["command"] == cmd for p in run.passages if p["agent"] not in run.agents),
        "warmup_state": warm_state,
        "any_command_delay": run.any_command_delay(),
        # added by the honest evaluation (the columns above rebuild the earlier reports byte for byte)
        "inherited": inherited,
        "detected": hit is not None and not inherited,
        "delay_all_passages": None if inherited else run.every_passage_delay(cmd),
        "heading_rule": heading_rule_score(ps, run.min_frames),
        "plain_share": plain_share_score(ps, run.min_frames),
    }


def cell_rows(
    entry: PanelEntry,
    stream: str,
    rows: list[Fed],
    records: list[dict],
    warmup: list[Fed],
    rates: dict,
    reference: MonitorReference | None,
    split: int = SPLIT,
) -> tuple[list[dict], list[dict]]:
    """Per condition of one stream: replay (warm-up +) the condition's traffic; one row per command.

    A junction cell is scored on its probes' passages of the probe's command (not on the follow_lane
    tails of turn probes), a CoRL cell on every passage of its command."""
    probe_cmd = {r["agent"]: r.get("command") for r in records}
    cells, out = [], []
    for cond in sorted({r["condition"] for r in records}):
        agents = {r["agent"] for r in records if r["condition"] == cond}
        mine = [r for r in rows if r.agent in agents]
        if not mine:
            continue
        run = _Condition(mine, warmup, agents, reference)
        for cmd in COMMAND_NAMES:
            ps = [
                p
                for p in run.after
                if p["command"] == cmd and (stream != "junctions" or probe_cmd.get(p["agent"]) == cmd)
            ]
            if ps:
                cell = _cell(entry, stream, cond, cmd, ps, run, rates, split)
                cells.append(cell)
                out += [{"cell": cell["cell"], **p} for p in ps]
    return cells, out


def hours_summary(entry_name: str, stream: str, rows: list[Fed], reference, rates: dict) -> dict:
    """Alarms over one long healthy stream (windows start again after each alarm)."""
    cond = stream.removeprefix("hours_")
    frame_s = rules_of(reference).frame_s
    passages, _ = replay(rows, reference, alarm_reset=True)
    alarms = [p for p in passages if p["state"] == "not_followed"]
    by_cmd = {}
    for cmd in COMMAND_NAMES:
        k, total = rates.get((cond, cmd), (0, 0))
        rate = k / total if total else None
        by_cmd[cmd] = {
            "follow": None if rate is None else round(rate, 4),
            "truth": truth_class(rate),
            "passages": sum(p["command"] == cmd for p in passages),
            "alarms": sum(p["command"] == cmd for p in alarms),
        }
    false = [p for p in alarms if by_cmd[p["command"]]["truth"] == "healthy"]
    hours = len(rows) * frame_s / 3600
    times = [r.time for r in rows]
    # simulated time of each alarm: frames served before it
    at = [round(int(np.searchsorted(times, p["ended"], side="right")) * frame_s / 3600, 4) for p in false]
    return {
        "entry": entry_name,
        "stream": stream,
        "condition": cond,
        "simulated_hours": round(hours, 3),
        "frames": len(rows),
        "wall_s": round(times[-1] - times[0], 1) if rows else 0.0,
        "passages": len(passages),
        "false_alarms": len(false),
        "false_alarm_hours": at,
        "hours_between_false_alarms": round(hours / len(false), 3) if false else None,
        "hours_without_false_alarm_lower": None if false else round(hours, 3),
        "by_command": by_cmd,
    }


def live_check(cell_dir: Path, stream: str, rows: list[Fed], reference, start: float, reset: bool) -> dict:
    """The stream replayed as the service saw it (from its last reset) against the live /monitor."""
    view_path = cell_dir / f"monitor_{stream}.json"
    if not view_path.exists():
        return {"stream": stream, "available": False}
    view = json.loads(view_path.read_text())
    at = view.get("_fetched_at", math.inf)
    served = [r for r in rows if r.time <= at]
    _, pm = replay(served, reference, resets=(start,) if reset else (), end=at)
    replayed = {v.command: v.state for v in pm.verdicts()}
    live = {k: v.get("verdict") for k, v in view["commands"].items()}
    return {
        "stream": stream,
        "available": True,
        "live": live,
        "replayed": replayed,
        "agree": all(live.get(k) == v for k, v in replayed.items()),
    }


def entry_cells(
    cell_dir: Path,
    entry: PanelEntry,
    reference: MonitorReference | None,
    bundle_rates: dict | None = None,
    served: MonitorReference | None = None,
    split: int = SPLIT,
    route_hints: bool = True,
) -> tuple[list[dict], list[dict], list[dict], list[dict]]:
    """(cells, passage records, hours summaries, live checks) of one driven entry. ``bundle_rates``:
    the follow rates of every fault-free entry of the same bundle (an hours entry's truth);
    ``route_hints=False``: the cells judge the traffic as if its client had sent no route hint (the
    live check always replays what was served)."""
    meta = json.loads((cell_dir / "meta.json").read_text())
    as_served = traffic_rows(cell_dir)
    rows = as_served if route_hints else [dataclasses.replace(r, hint=None) for r in as_served]
    probes = read_jsonl(cell_dir / "junctions.jsonl")
    rates = follow_rates(probes)
    streams = meta["streams"]

    def within(name: str) -> list[Fed]:
        s = streams[name]
        return [r for r in rows if s["start"] <= r.time <= s["end"] + GAP_S]

    warm = within("warmup") if "warmup" in streams else []
    cells, records = cell_rows(entry, "junctions", within("junctions"), probes, warm, rates, reference, split)
    if "corl" in streams:
        c, r = cell_rows(
            entry, "corl", within("corl"), read_jsonl(cell_dir / "corl.jsonl"), [], rates, reference, split
        )
        cells, records = cells + c, records + r
    all_rates = {**(bundle_rates or {}), **rates}
    hours = [
        hours_summary(entry.name, n, within(n), reference, all_rates)
        for n in streams
        if n.startswith("hours_")
    ]
    checks = []
    for name, s in streams.items():
        # the live monitor saw everything since its last reset: a fault's junctions follow the warm-up
        start = streams["warmup"]["start"] if not s["reset_before"] and "warmup" in streams else s["start"]
        mine = [x for x in as_served if start <= x.time]
        # the live check replays with the reference the service itself used (the bundle's)
        checks.append(
            live_check(cell_dir, name, mine, served if served is not None else reference, start, True)
        )
    return cells, records, hours, checks


def evaluate(
    out: Path | list[Path],
    panel_dir: Path,
    reference_fn=None,
    split: int | None = None,
    splits=None,
    route_hints: bool = True,
) -> dict:
    """Every driven entry under ``out/cells`` (or under each of several such folders; an entry name may
    appear once); ``reference_fn(entry)`` overrides the bundles' reference (design work on the
    development part); ``split``: which split's parts the cells fall in (default ``SPLIT``) among
    ``splits`` (default: the grid panel's; another panel file's for its entries); ``route_hints``:
    False judges the traffic without the route hints its clients sent (the same traffic, both ways)."""
    outs = out if isinstance(out, list) else [out]
    dirs = [d.parent for o in outs for d in sorted((o / "cells").glob("*/done.json"))]
    names = [d.name for d in dirs]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"entries {twice} are in more than one of {[str(o) for o in outs]}")
    entries = {d: PanelEntry(**json.loads((d / "meta.json").read_text())["entry"]) for d in dirs}
    by_bundle: dict[str, list[dict]] = defaultdict(list)
    for d, e in entries.items():
        if not e.fault:
            by_bundle[e.bundle] += read_jsonl(d / "junctions.jsonl")
    cells, records, hours, checks = [], [], [], []
    number = SPLIT if split is None else split
    which = (number, tuple(splits)) if splits else number  # the split, and its panel's splits
    for d, e in entries.items():
        served = served_reference(d, panel_dir, e.bundle)
        ref = reference_fn(e) if reference_fn else served
        c, r, h, k = entry_cells(d, e, ref, follow_rates(by_bundle[e.bundle]), served, which, route_hints)
        cells, records, hours = cells + c, records + r, hours + h
        checks += [{"entry": e.name, **x} for x in k]
    parts = {p: part_summary([c for c in cells if c["part"] == p]) for p in (DEV, HELD_OUT)}
    by_stream = {
        f"{p}/{s}": part_summary([c for c in cells if c["part"] == p and c["stream"] == s])
        for p in (DEV, HELD_OUT)
        for s in ("junctions", "corl")
    }
    return {
        "route_hints": route_hints,
        "parts": parts,
        "by_stream": by_stream,
        "cells": cells,
        "records": records,
        "hours": hours,
        "live": checks,
    }
