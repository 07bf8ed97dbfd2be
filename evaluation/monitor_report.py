"""The monitor evaluation's report: replay the recorded traffic through the monitor, score it per cell.

The service's monitor is deterministic given what it is fed (command, steer, speed, agent, whether
the frame repeats the agent's previous one, and the time), and the service logs exactly that per
frame. So each entry's ``traffic.jsonl`` is replayed through ``sncm.passages.PassageMonitor`` — the
code the service runs — with the reference of the entry's bundle:

- **per cell** (entry, stream, condition, command), from a fresh monitor fed only that cell's
  traffic (a fault cell: the warm-up first, delay from the fault's onset): every passage with the
  verdict after it; the cell's **score** (share of its passages unlike the demonstrations, or frozen
  / stalled: whichever is larger), its final verdict, and its **delay** (passages of that command,
  and simulated seconds of the cell's traffic, from onset to the first "not followed");
- the **truth** of a cell is the junction test: the share of the cell's probes whose exit was the
  commanded one (a CoRL cell takes its entry's junction figure in the same condition). Cells with
  follow < 80 % should be flagged, cells with follow >= 95 % should not; between is grey;
- **hours** streams: every alarm (a verdict turning to "not followed"; the command's windows start
  again after it, as after an operator's acknowledgement) over the simulated time: the time
  between false alarms, on commands the policy follows >= 95 % in that condition;
- a **live check**: the whole stream replayed as the service saw it gives, at the stream's end, the
  verdicts the live ``/monitor`` reported (``monitor_<stream>.json``).

    sncm-bench monitor report --out DIR [--panel-dir runs/panel]
"""

from __future__ import annotations

import argparse
import gzip
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from sncm import machine, provenance
from sncm.commands import COMMAND_NAMES
from sncm.evaluation.monitor_panel import DEV, HELD_OUT, SPLIT, PanelEntry
from sncm.passages import PassageMonitor, PassageRules

DT_S = 0.1  # the simulator's step [s]
FAILING, HEALTHY = 0.80, 0.95  # follow-rate bounds of the two classes
MAX_DELAY = 30  # passages: a failing cell flagged later than this (or never) is a miss
GAP_S = 2.0  # the service's default monitor_passage_gap_s
RESULT_FILE, CELLS_FILE, PASSAGES_FILE, REPORT_FILE = (
    "results.json",
    "cells.jsonl",
    "passages.jsonl.gz",
    "report.md",
)
TRAFFIC_FILE, PACKED_TRAFFIC, SERVED_REFERENCE = "traffic.jsonl", "traffic.jsonl.gz", "served_reference.json"


def read_jsonl(path: Path) -> list:
    """The rows of a JSON-lines file, or of its packed ``.gz`` twin; [] when neither exists."""
    if not path.exists() and path.suffix != ".gz" and path.with_name(path.name + ".gz").exists():
        path = path.with_name(path.name + ".gz")
    if not path.exists():
        return []
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as f:
        return [json.loads(line) for line in f if line.strip()]


def traffic_rows(cell_dir: Path) -> list[tuple]:
    """(time, agent, command index, steer, speed, repeated) per served frame, in serving order (from
    the service's ``traffic.jsonl``, or the packed ``traffic.jsonl.gz``)."""
    index = {n: i for i, n in enumerate(COMMAND_NAMES)}
    last: dict[str, int] = {}
    out = []
    path = cell_dir / TRAFFIC_FILE
    if not path.exists() and (cell_dir / PACKED_TRAFFIC).exists():
        path = cell_dir / PACKED_TRAFFIC
    for t, agent, cmd, steer, speed, digest in read_jsonl(path):
        repeated = last.get(agent) == digest
        last[agent] = digest
        out.append((t, agent, index[cmd], steer, speed, repeated))
    return out


def replay(
    rows: list[tuple],
    reference: dict | None,
    *,
    resets: tuple[float, ...] = (),
    alarm_reset: bool = False,
    end: float = math.inf,
) -> tuple[list[dict], PassageMonitor]:
    """Feed ``rows`` to a fresh ``PassageMonitor``; returns every closed passage (its judgement and the
    command's verdict right after it) and the monitor.

    ``resets``: times at which the monitor starts again (the live ``/monitor/reset`` calls);
    ``alarm_reset``: a command's windows start again after each alarm (the hours streams);
    ``end``: the time the state is read at (passages idle for the gap by then are closed; all by default)."""
    pm = PassageMonitor(reference, gap_s=GAP_S)
    out: list[dict] = []

    def note(j) -> None:
        v = pm.verdicts()[j.command]
        out.append(
            {
                **j.to_dict(),
                "state": v["state"],
                "unlike_in_window": v["steering"]["flagged"],
                "interrupted_in_window": v["interrupted"]["flagged"],
            }
        )
        if alarm_reset and v["state"] == "not_followed":
            pm.restart(j.command)

    pm.listener = note
    pending = sorted(resets)
    for t, agent, c, steer, speed, rep in rows:
        while pending and t >= pending[0]:
            pm.reset()  # as the live reset: open passages are dropped
            pending.pop(0)
        pm.feed(c, steer, speed, agent, rep, t)
    pm.close_idle(end)
    return out, pm


# -- cells ------------------------------------------------------------------------------------------
def follow_rates(probes: list[dict]) -> dict[tuple[str, str], tuple[int, int]]:
    """(condition, command) -> (followed, probes)."""
    out: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0])
    for r in probes:
        k = (r["condition"], r["command"])
        out[k][0] += bool(r["followed"])
        out[k][1] += 1
    return {k: (v[0], v[1]) for k, v in out.items()}


def truth_class(rate: float | None) -> str:
    if rate is None:
        return "unknown"
    return "failing" if rate < FAILING else "healthy" if rate >= HEALTHY else "grey"


def _interrupted(p: dict) -> bool:
    """A passage record frozen, stalled, unfinished or stuck after (``Judgement.interrupted``)."""
    return bool(p["frozen"] or p["stalled"] or p["unfinished"] or p.get("stuck_after", False))


def _score(
    passages: list[dict],
    turn_percentiles: list[float] | None = None,
    min_frames: int = 10,
    turn_short: float | None = None,
    combined: bool = False,
) -> float | None:
    """A cell's score: the largest of its unlike share, its interrupted share, with the combined signal
    (``ReferenceConfig.combined``) the share unlike or interrupted, and, for a turn command,
    1 - 2 x the mean percentile of its commanded-direction peaks among the demonstrations and
    ``turn_short`` (how far its turns end short of the demonstrations', see ``_turn_short``);
    None when nothing was judged."""
    judged = [p for p in passages if p["kind"] == "judged"]
    framed = [p for p in passages if p["frames"] >= min_frames]
    if not judged and not framed:
        return None
    unlike = sum(p["unlike"] for p in judged) / len(judged) if judged else 0.0
    stops = sum(_interrupted(p) for p in framed) / len(framed) if framed else 0.0
    shift = max(0.0, 1 - 2 * float(np.mean(turn_percentiles))) if turn_percentiles else 0.0
    # the combined signal's share: unlike or interrupted (references with it; 0 before)
    either = sum(p["unlike"] or _interrupted(p) for p in framed) / len(framed) if framed and combined else 0.0
    return round(max(unlike, stops, shift, turn_short or 0.0, either), 4)


def _turn_short(passages: list[dict], reference: dict | None) -> float | None:
    """For a turn command with the heading shift test on: the mean heading change toward the command
    short of the demonstrations' mean, over twice the test's bound, in [0, 1] (0.5 = at the bound)."""
    from sncm.passages import N_PEAKS, toward

    if not passages or reference is None:
        return None
    bound = float((reference.get("config") or {}).get("shift_yaw_share", 0.0))
    cmd = passages[0]["command"]
    mean = (reference["commands"].get(cmd) or {}).get("turn_yaw_mean")
    turns = [
        p["features"][N_PEAKS] for p in passages if p["kind"] == "judged" and len(p["features"]) > N_PEAKS
    ]
    if bound <= 0 or mean is None or not turns:
        return None
    short = mean - float(np.mean(toward(COMMAND_NAMES.index(cmd), np.asarray(turns))))
    return min(1.0, max(0.0, short / (2 * bound * abs(mean))))


def _min_frames(reference: dict | None) -> int:
    """The reference's passage rule: frames a passage needs to count (the interrupted signal's)."""
    return int(((reference or {}).get("rules") or {}).get("min_frames", PassageRules().min_frames))


def _turn_pcts(passages: list[dict], reference: dict | None) -> list[float] | None:
    from sncm.passages import turn_percentile

    if not passages or reference is None:
        return None
    if float((reference.get("config") or {}).get("shift_bound", 0.0)) <= 0:
        return (
            None  # the peak shift test is off: its percentiles are no part of the verdict, nor of the score
        )
    cmd = passages[0]["command"]
    q = (reference["commands"].get(cmd) or {}).get("turn_quantiles")
    if q is None:
        return None
    ci = COMMAND_NAMES.index(cmd)
    qs = np.asarray(q)
    return [turn_percentile(ci, tuple(p["features"]), qs) for p in passages if p["kind"] == "judged"] or None


def cell_rows(
    entry,
    stream: str,
    rows: list[tuple],
    records: list[dict],
    warmup: list[tuple],
    rates: dict,
    reference: dict | None,
    split: int = SPLIT,
) -> tuple[list[dict], list[dict]]:
    """Per condition of one stream: replay (warm-up +) the condition's traffic; one row per command
    (its part: development or held out in ``split``).

    The monitor is fed all of the condition's traffic; a junction cell is scored on its probes'
    passages of the probe's command (not on the follow_lane tails of turn probes), a CoRL cell on
    every passage of its command."""
    probe_cmd = {r["agent"]: r.get("command") for r in records}
    cells, out = [], []
    for cond in sorted({r["condition"] for r in records}):
        agents = {r["agent"] for r in records if r["condition"] == cond}
        mine = [r for r in rows if r[1] in agents]
        if not mine:
            continue
        passages, _ = replay(warmup + mine, reference)
        after = [p for p in passages if p["agent"] in agents]
        flagged_before = {c for c in COMMAND_NAMES if _state_before(passages, agents, c) == "not_followed"}
        first = next(
            (
                i
                for i, p in enumerate(after)
                if p["state"] == "not_followed" and p["command"] not in flagged_before
            ),
            None,
        )
        any_delay = (
            None
            if first is None
            else {"passages": first + 1, "s": round(sum(p["frames"] for p in after[: first + 1]) * DT_S, 1)}
        )
        for cmd in COMMAND_NAMES:
            ps = [
                p
                for p in after
                if p["command"] == cmd and (stream != "junctions" or probe_cmd.get(p["agent"]) == cmd)
            ]
            if not ps:
                continue
            hit = next((i for i, p in enumerate(ps) if p["state"] == "not_followed"), None)
            k, total = rates.get((cond, cmd), (0, 0))
            rate = k / total if total else None
            cell = {
                "cell": f"{entry.name}/{stream}/{cond}/{cmd}",
                "entry": entry.name,
                "bundle": entry.bundle,
                "fault": entry.fault,
                "stream": stream,
                "condition": cond,
                "command": cmd,
                "part": entry.part_of(cond, split),
                "follow": None if rate is None else round(rate, 4),
                "followed": k,
                "probes": total,
                "truth": truth_class(rate),
                "passages": len(ps),
                "judged": sum(p["kind"] == "judged" for p in ps),
                "unlike": sum(p["unlike"] for p in ps),
                "interrupted": sum(_interrupted(p) for p in ps),
                "score": _score(
                    ps,
                    _turn_pcts(ps, reference),
                    _min_frames(reference),
                    _turn_short(ps, reference),
                    bool(((reference or {}).get("config") or {}).get("combined", False)),
                ),
                "final_state": ps[-1]["state"],
                "flagged": hit is not None,
                "delay_passages": None if hit is None else hit + 1,
                # simulated seconds of this command's passages from the onset to the detection
                "delay_s": None if hit is None else round(sum(p["frames"] for p in ps[: hit + 1]) * DT_S, 1),
                "warmup_passages": sum(p["command"] == cmd for p in passages if p["agent"] not in agents),
                "warmup_state": _state_before(passages, agents, cmd),
                # the first "not followed" after the onset on a command that was not flagged at the onset
                "any_command_delay": any_delay,
            }
            cells.append(cell)
            out += [{"cell": cell["cell"], **p} for p in ps]
    return cells, out


def _state_before(passages: list[dict], agents: set[str], cmd: str) -> str | None:
    """The command's verdict at the end of the warm-up (None without one)."""
    last = None
    for p in passages:
        if p["agent"] in agents:
            break
        if p["command"] == cmd:
            last = p["state"]
    return last


def hours_summary(entry_name: str, stream: str, rows: list[tuple], reference, rates: dict) -> dict:
    """Alarms over one long healthy stream (windows start again after each alarm)."""
    cond = stream.removeprefix("hours_")
    passages, _ = replay(rows, reference, alarm_reset=True)
    frames = len(rows)
    alarms = [p for p in passages if p["state"] == "not_followed"]
    by_cmd = {}
    for cmd in COMMAND_NAMES:
        k, total = rates.get((cond, cmd), (0, 0))
        rate = k / total if total else None
        mine = [p for p in alarms if p["command"] == cmd]
        by_cmd[cmd] = {
            "follow": None if rate is None else round(rate, 4),
            "truth": truth_class(rate),
            "passages": sum(p["command"] == cmd for p in passages),
            "alarms": len(mine),
        }
    false = [p for p in alarms if by_cmd[p["command"]]["truth"] == "healthy"]
    hours = frames * DT_S / 3600
    t0 = rows[0][0] if rows else 0.0
    # simulated time of each alarm: frames served before it
    times = [r[0] for r in rows]
    at = [round(int(np.searchsorted(times, p["ended"], side="right")) * DT_S / 3600, 4) for p in false]
    return {
        "entry": entry_name,
        "stream": stream,
        "condition": cond,
        "simulated_hours": round(hours, 3),
        "frames": frames,
        "wall_s": round(times[-1] - t0, 1) if rows else 0.0,
        "passages": len(passages),
        "false_alarms": len(false),
        "false_alarm_hours": at,
        "hours_between_false_alarms": round(hours / len(false), 3) if false else None,
        "hours_without_false_alarm_lower": None if false else round(hours, 3),
        "by_command": by_cmd,
    }


def live_check(cell_dir: Path, stream: str, rows: list[tuple], reference, start: float, reset: bool) -> dict:
    """The stream replayed as the service saw it (from its last reset) against the live /monitor."""
    view_path = cell_dir / f"monitor_{stream}.json"
    if not view_path.exists():
        return {"stream": stream, "available": False}
    view = json.loads(view_path.read_text())
    at = view.get("_fetched_at", math.inf)
    served = [r for r in rows if r[0] <= at]
    resets = (start,) if reset else ()
    _, pm = replay(served, reference, resets=resets, end=at)
    replayed = {v["command"]: v for v in pm.verdicts()}
    live = {k: v.get("verdict") for k, v in view["commands"].items()}
    return {
        "stream": stream,
        "available": True,
        "live": live,
        "replayed": {k: v["state"] for k, v in replayed.items()},
        "agree": all(live.get(k) == v["state"] for k, v in replayed.items()),
    }


# -- the whole evaluation ---------------------------------------------------------------------------
def auroc(pos: list[float], neg: list[float]) -> float | None:
    """P(score of a failing cell > score of a healthy one), ties counted one half (Mann-Whitney)."""
    if not pos or not neg:
        return None
    p, n = np.asarray(pos, dtype=float)[:, None], np.asarray(neg, dtype=float)[None, :]
    return float(((p > n).sum() + 0.5 * (p == n).sum()) / (p.size * n.size))


def part_summary(cells: list[dict]) -> dict:
    """AUROC, misses and delays of failing cells, false verdicts on healthy cells."""
    scored = [c for c in cells if c["score"] is not None]
    failing = [c for c in scored if c["truth"] == "failing"]
    healthy = [c for c in scored if c["truth"] == "healthy"]
    delays = [c["delay_passages"] for c in failing if c["flagged"]]
    within = [c for c in failing if c["flagged"] and c["delay_passages"] <= MAX_DELAY]
    return {
        "cells": len(cells),
        "failing": len(failing),
        "healthy": len(healthy),
        "grey": sum(c["truth"] == "grey" for c in scored),
        "auroc": auroc([c["score"] for c in failing], [c["score"] for c in healthy]),
        "failing_flagged": sum(c["flagged"] for c in failing),
        "miss_rate": None if not failing else round(1 - len(within) / len(failing), 4),
        "median_delay_passages": None if not delays else float(np.median(delays)),
        "max_delay_passages": None if not delays else int(max(delays)),
        "median_delay_s": None
        if not delays
        else float(np.median([c["delay_s"] for c in failing if c["flagged"]])),
        "healthy_flagged": sum(c["flagged"] for c in healthy),
        "missed": [c["cell"] for c in failing if not (c["flagged"] and c["delay_passages"] <= MAX_DELAY)],
        "false_flags": [c["cell"] for c in healthy if c["flagged"]],
    }


def entry_cells(
    cell_dir: Path,
    entry,
    reference: dict | None,
    bundle_rates: dict | None = None,
    served_reference: dict | None = None,
    split: int = SPLIT,
) -> tuple[list[dict], list[dict], list[dict], list[dict]]:
    """(cells, passage records, hours summaries, live checks) of one driven entry. ``bundle_rates``:
    the follow rates of every fault-free entry of the same bundle (an hours entry's truth); ``split``:
    whose parts the cells are in."""
    meta = json.loads((cell_dir / "meta.json").read_text())
    rows = traffic_rows(cell_dir)
    probes = read_jsonl(cell_dir / "junctions.jsonl")
    rates = follow_rates(probes)
    all_rates = {**(bundle_rates or {}), **rates}
    streams = meta["streams"]

    def within(name: str) -> list[tuple]:
        s = streams[name]
        return [r for r in rows if s["start"] <= r[0] <= s["end"] + GAP_S]

    warm_rows = within("warmup") if "warmup" in streams else []
    cells, records, hours, checks = [], [], [], []
    c, r = cell_rows(entry, "junctions", within("junctions"), probes, warm_rows, rates, reference, split)
    cells += c
    records += r
    if "corl" in streams:
        eps = read_jsonl(cell_dir / "corl.jsonl")
        c, r = cell_rows(entry, "corl", within("corl"), eps, [], rates, reference, split)
        cells += c
        records += r
    for name in streams:
        if name.startswith("hours_"):
            hours.append(hours_summary(entry.name, name, within(name), reference, all_rates))
    for name, s in streams.items():
        # the live monitor saw everything since its last reset: a fault's junctions follow the warm-up
        start = streams["warmup"]["start"] if not s["reset_before"] and "warmup" in streams else s["start"]
        mine = [x for x in rows if start <= x[0]]
        # the live check replays with the reference the service itself used (the bundle's)
        live_ref = served_reference if served_reference is not None else reference
        checks.append(live_check(cell_dir, name, mine, live_ref, start, True))
    return cells, records, hours, checks


def bundle_reference(panel_dir: Path, bundle: str) -> dict | None:
    m = json.loads((panel_dir / "bundles" / bundle / "manifest.json").read_text())
    return m.get("monitor")


def served_reference(cell_dir: Path, panel_dir: Path, bundle: str) -> dict | None:
    """The reference the entry's service ran with: its bundle's, or the packed copy beside the traffic."""
    if (panel_dir / "bundles" / bundle / "manifest.json").exists():
        return bundle_reference(panel_dir, bundle)
    if (cell_dir / SERVED_REFERENCE).exists():
        return json.loads((cell_dir / SERVED_REFERENCE).read_text())
    return None


def pack(out: Path, panel_dir: Path, dest: Path) -> list[str]:
    """Copy every finished entry's records under ``out/cells`` to ``dest/cells`` in a form to commit:
    the traffic log gzipped with its floats rounded (time 1 ms, steer 1e-5, speed 1 mm/s) and its frame
    digests cut to 12 hex digits (enough to tell a repeated frame), the probe and episode records, the
    live views, meta and the served reference. ``report --out dest`` then scores them without the
    panel's bundles. Returns the entries packed."""
    import shutil

    finished = sorted((out / "cells").glob("*/done.json"))
    if not finished:
        raise ValueError(
            f"no finished entry under {out / 'cells'} (each needs its done.json): nothing to pack"
        )
    done = []
    for d in finished:
        src = d.parent
        meta = json.loads((src / "meta.json").read_text())
        to = dest / "cells" / src.name
        to.mkdir(parents=True, exist_ok=True)
        for f in src.iterdir():
            if f.suffix == ".jsonl" and f.name != TRAFFIC_FILE:  # probe / episode records, gzipped
                with f.open("rb") as fin, gzip.open(to / (f.name + ".gz"), "wb", compresslevel=9) as fout:
                    shutil.copyfileobj(fin, fout)
            elif f.name.startswith("monitor_") or f.name in ("meta.json", "done.json"):
                shutil.copyfile(f, to / f.name)
        with (
            (src / TRAFFIC_FILE).open() as fin,
            gzip.open(to / PACKED_TRAFFIC, "wt", compresslevel=9) as fout,
        ):
            for line in fin:
                if line.strip():
                    t, agent, cmd, steer, speed, digest = json.loads(line)
                    row = [round(t, 3), agent, cmd, round(steer, 5), round(speed, 3), str(digest)[:12]]
                    fout.write(json.dumps(row, separators=(",", ":")) + "\n")
        ref = served_reference(src, panel_dir, meta["bundle"])
        if ref is not None:
            (to / SERVED_REFERENCE).write_text(json.dumps(ref))
        done.append(src.name)
    return done


def evaluate(out: Path | list[Path], panel_dir: Path, reference_fn=None, split: int | None = None) -> dict:
    """Every driven entry under ``out/cells`` (or under each of several such folders: e.g. a split's
    new entries beside the committed traffic of the earlier ones; an entry name may appear once);
    ``reference_fn(entry)`` overrides the bundles' reference (design exploration on the development part);
    ``split``: which split's development / held-out parts the cells fall in (default ``SPLIT``)."""
    cells, records, hours, checks = [], [], [], []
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
    for d, e in entries.items():
        served = served_reference(d, panel_dir, e.bundle)
        ref = reference_fn(e) if reference_fn else served
        c, r, h, k = entry_cells(
            d, e, ref, follow_rates(by_bundle[e.bundle]), served, SPLIT if split is None else split
        )
        cells += c
        records += r
        hours += h
        checks += [{"entry": e.name, **x} for x in k]
    parts = {p: part_summary([c for c in cells if c["part"] == p]) for p in (DEV, HELD_OUT)}
    by_stream = {
        f"{p}/{s}": part_summary([c for c in cells if c["part"] == p and c["stream"] == s])
        for p in (DEV, HELD_OUT)
        for s in ("junctions", "corl")
    }
    return {
        "parts": parts,
        "by_stream": by_stream,
        "cells": cells,
        "records": records,
        "hours": hours,
        "live": checks,
    }


def _fmt(x, pct: bool = False) -> str:
    if x is None:
        return "–"
    if pct:
        return f"{100 * x:.0f} %"
    return f"{x:.3f}" if isinstance(x, float) else str(x)


def markdown(res: dict, meta: dict) -> str:
    lines = [
        "# The monitor on real traffic",
        "",
        f"Machine: {meta['machine']}. Commit: {meta.get('commit', '?')}. Rebuilt from `{CELLS_FILE}` and "
        f"`{PASSAGES_FILE}` by `{meta['command']}`.",
        "",
        f"Cells are (entry, stream, condition, command); truth = the junction test's follow rate: failing "
        f"< {FAILING:.0%}, healthy >= {HEALTHY:.0%}. Score = the largest of: the share of the cell's passages "
        f"unlike the demonstrations, the share interrupted (frozen, stalled, unfinished, stuck after), and for a turn "
        f"how far its mean heading change ends short of the demonstrations' (0.5 = at the heading shift test's bound) "
        f"or, with the peak shift test on, 1 - 2 x the mean percentile of its turn peaks. A miss = a failing cell not flagged within {MAX_DELAY} passages.",
        "",
        "| part | cells | failing | healthy | grey | AUROC | failing flagged | miss rate | median delay [passages] | max delay | median delay [s] | healthy flagged |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, p in {**res["parts"], **res["by_stream"]}.items():
        if not p["cells"]:
            continue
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
    lines += [
        "",
        "## Cells",
        "",
        "| cell | part | follow | truth | passages | unlike | interrupted | score | verdict at end | delay [passages] | delay [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in res["cells"]:
        lines.append(
            f"| {c['cell']} | {c['part']} | {_fmt(c['follow'], True)} ({c['followed']}/{c['probes']}) | {c['truth']} | {c['passages']} | "
            f"{c['unlike']} | {c['interrupted']} | {_fmt(c['score'])} | {c['final_state']} | {_fmt(c['delay_passages'])} | {_fmt(c['delay_s'])} |"
        )
    faults = [c for c in res["cells"] if c["fault"] and c["stream"] == "junctions"]
    if faults:
        lines += [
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
    if res["hours"]:
        lines += [
            "",
            "## Healthy hours (time between false alarms)",
            "",
            "| entry | condition | simulated hours | passages | false alarms | hours between | alarms per command (follow) |",
            "|---|---|---|---|---|---|---|",
        ]
        for h in res["hours"]:
            per = "; ".join(
                f"{k} {v['alarms']} ({_fmt(v['follow'], True)})" for k, v in h["by_command"].items()
            )
            lines.append(
                f"| {h['entry']} | {h['condition']} | {h['simulated_hours']} | {h['passages']} | {h['false_alarms']} | "
                f"{_fmt(h['hours_between_false_alarms']) if h['false_alarms'] else '> ' + str(h['simulated_hours'])} | {per} |"
            )
    agree = [c for c in res["live"] if c.get("available")]
    lines += [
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
        if not cs:  # a part the report does not hold (--part): no legend entry for it
            continue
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


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="sncm-bench monitor report", description="Score the recorded panel traffic."
    )
    p.add_argument(
        "--out",
        type=Path,
        action="append",
        required=True,
        help="the folder `sncm-bench monitor run` wrote (cells/), or its packed traffic; repeat it to "
        "score several together (then --results is needed)",
    )
    p.add_argument(
        "--panel-dir", type=Path, default=Path("runs/panel"), help="where the bundles are (their references)"
    )
    p.add_argument("--results", type=Path, default=None, help="where to write the report (default: --out)")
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
        help="with --demonstrations: JSON of ReferenceConfig fields to change (design work), e.g. "
        "'{\"shift_bound\": 0.25}'",
    )
    p.add_argument(
        "--passage-rules",
        default=None,
        help="with --demonstrations: JSON of PassageRules fields to change (design work), e.g. "
        "'{\"stuck_after_frames\": -1}'",
    )
    p.add_argument("--part", choices=(DEV, HELD_OUT, "all"), default="all", help="which cells to report")
    p.add_argument(
        "--split",
        type=int,
        choices=(1, 2, 3, 4),
        default=SPLIT,
        help=f"the split whose development / held-out parts the cells are in (default {SPLIT}; "
        "evaluation/monitor_panel.py says which entries each holds out)",
    )
    p.add_argument(
        "--from-records",
        action="store_true",
        help="only rebuild report.md and the PNG from the records in --results (cells.jsonl, results.json)",
    )
    args = p.parse_args(argv)
    if len(args.out) > 1 and args.results is None:
        p.error("several --out folders need --results (where the report goes)")
    outs, args.out = args.out, args.out[0]
    if args.from_records:
        text = rebuild(args.results or args.out)
        print(text)
        return 0
    fn = None
    if args.demonstrations is not None:
        from sncm.passages import PassageRules, ReferenceConfig, reference_from

        try:
            changes = json.loads(args.reference_config) if args.reference_config else {}
            cfg = ReferenceConfig(**changes)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"--reference-config {args.reference_config!r}: {exc}") from None
        try:
            rules = PassageRules(**(json.loads(args.passage_rules) if args.passage_rules else {}))
        except (ValueError, TypeError) as exc:
            raise ValueError(f"--passage-rules {args.passage_rules!r}: {exc}") from None
        ref = reference_from(args.demonstrations, rules=rules, cfg=cfg)
        fn = lambda e: ref  # noqa: E731  (one reference: it depends on the demonstrations only)
    res = evaluate(outs, args.panel_dir, fn, args.split)
    res["split"] = args.split
    if args.demonstrations is not None:
        (args.results or args.out).mkdir(parents=True, exist_ok=True)
        (args.results or args.out).joinpath("reference.json").write_text(json.dumps(ref, indent=1))
    if args.part != "all":
        res["cells"] = [c for c in res["cells"] if c["part"] == args.part]
        res["records"] = [r for r in res["records"] if any(r["cell"] == c["cell"] for c in res["cells"])]
        res["parts"] = {args.part: res["parts"][args.part]}
        res["by_stream"] = {k: v for k, v in res["by_stream"].items() if k.startswith(args.part)}
    dest = args.results or args.out
    dest.mkdir(parents=True, exist_ok=True)
    prov = provenance.describe(base=dest, command=["sncm-bench", "monitor", "report", *argv])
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
    (dest / REPORT_FILE).write_text(markdown(res, meta))
    plot(res, dest / "monitor_eval.png")
    print(markdown(res, meta))
    return 0


def rebuild(dest: Path) -> str:
    """report.md and the PNG from the records alone (cells.jsonl and results.json in ``dest``)."""
    saved = json.loads((dest / RESULT_FILE).read_text())
    res = {**saved, "cells": read_jsonl(dest / CELLS_FILE), "records": []}
    text = markdown(res, saved)
    (dest / REPORT_FILE).write_text(text)
    plot(res, dest / "monitor_eval.png")
    return text
