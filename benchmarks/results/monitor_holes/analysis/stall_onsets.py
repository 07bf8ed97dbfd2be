"""How each long stall in the served traffic began: the hardest deceleration before the car stood.

    python benchmarks/results/monitor_holes/analysis/stall_onsets.py > .../stall_onsets.txt

Reads the packed traffic of every cell (``traffic/cells/*/traffic.jsonl.gz`` of this folder and of
``hours_long/``: one row per served frame, [time, agent, command, steer, speed m/s, digest]); per
agent, every run of >= 100 frames below 0.5 m/s (the monitor's *stalled*: 10 s at 10 Hz) that does
not open the agent's stream; the largest frame-to-frame speed drop in the 20 frames before it, as
m/s² at the simulator's 10 Hz; and whether that agent's episode record (the cell's other
``*.jsonl.gz``, rows with ``"record": "episode"``) has a collision. A collision stops a car within a
frame or two (tens of m/s²); braking behind a queue is a few m/s². A question for the monitor's next
design, not a verdict.
"""

from __future__ import annotations

import collections
import gzip
import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent.parent
MIN_SPEED, RUN, BEFORE, HZ = 0.5, 100, 20, 10.0
GENTLE = 8.0  # [m/s²] above the hardest braking a driver plans; below any impact seen here


def collided(cell: Path) -> dict[str, bool]:
    """agent -> its episode had a collision (cells whose records name the agent)."""
    out = {}
    for path in cell.glob("*.jsonl.gz"):
        if path.name == "traffic.jsonl.gz":
            continue
        with gzip.open(path, "rt") as f:
            for line in f:
                r = json.loads(line)
                if r.get("record") == "episode" and r.get("agent"):
                    out[r["agent"]] = sum((r.get("collisions") or {}).values()) > 0
    return out


def stalls(vs: np.ndarray) -> list[tuple[int, float]]:
    """(first still frame, onset m/s²) of every run of >= RUN frames below MIN_SPEED that does not open
    the series: the largest frame-to-frame drop in the BEFORE frames before it, at HZ."""
    still, out, i = vs < MIN_SPEED, [], 0
    while i < len(vs):
        if not still[i]:
            i += 1
            continue
        j = i
        while j < len(vs) and still[j]:
            j += 1
        if j - i >= RUN and i > 0:
            out.append((i, float(np.max(-np.diff(vs[max(0, i - BEFORE) : i + 1]))) * HZ))
        i = j
    return out


def onsets(path: Path) -> list[tuple[float, str]]:
    speeds = collections.defaultdict(list)
    with gzip.open(path, "rt") as f:
        for line in f:
            row = json.loads(line)
            speeds[row[1]].append(row[4])
    return sorted((onset, a) for a, v in speeds.items() for _, onset in stalls(np.asarray(v)))


def main() -> None:
    print(__doc__.split("\n\n")[0])
    for run in ("traffic", "hours_long/traffic"):
        for cell in sorted((HERE / run / "cells").glob("*/traffic.jsonl.gz")):
            d, crash = onsets(cell), collided(cell.parent)
            parts = []
            for name, keep in (("gentle", lambda x: x <= GENTLE), ("abrupt", lambda x: x > GENTLE)):
                mine = [(x, a) for x, a in d if keep(x)]
                known = [a for _, a in mine if a in crash]
                told = f", {sum(crash[a] for a in known)} of {len(known)} with a collision" if known else ""
                parts.append(f"{len(mine):2d} {name}{told}")
            print(
                f"{run.split('/')[0]:>10} {cell.parent.name:<14} {len(d):3d} stalls: {'; '.join(parts)}; "
                f"onsets m/s² {[round(x, 1) for x, _ in d]}"
            )
    hours_timeline(HERE / "hours_long")
    alarm_triggers(HERE)


def alarm_triggers(folder: Path) -> None:
    """Which count raised each held-out cell's first *not followed* verdict: the window's unlike
    passages (>= the reference's ``alarm``), its interrupted ones (>= ``interrupted_alarm``), or both."""
    with gzip.open(folder / "passages.jsonl.gz", "rt") as f:
        rows = [json.loads(line) for line in f]
    cells = {c["cell"]: c for c in map(json.loads, (folder / "cells.jsonl").read_text().splitlines())}
    refs = {
        p.parent.name: json.loads(p.read_text())["commands"]
        for p in (folder / "traffic" / "cells").glob("*/served_reference.json")
    }
    first: dict[str, dict] = {}
    for r in rows:
        if r["state"] == "not_followed":
            first.setdefault(r["cell"], r)
    by: dict[tuple, list[str]] = collections.defaultdict(list)
    for name, r in first.items():
        ref = refs[cells[name]["entry"]][r["command"]]
        why = [
            k
            for k, n, bar in (
                ("unlike", r["unlike_in_window"], ref["alarm"]),
                ("interrupted", r["interrupted_in_window"], ref["interrupted_alarm"]),
            )
            if n >= bar
        ]
        by[(cells[name]["truth"], " + ".join(why))].append(name)
    print("\nheld-out cells flagged, by what raised the first verdict (truth, count):")
    for (truth, why), names in sorted(by.items()):
        print(f"  {truth:<8} {why:<22} {len(names):2d}  {', '.join(sorted(names))}")


def hours_timeline(folder: Path) -> None:
    """The hours streams: each stall's place in its stream (simulated hours, frames / 36 000 as the
    evaluation counts them), its command and onset, beside the alarms ``results.json`` records."""
    rows = []
    with gzip.open(folder / "traffic/cells/best-hours/traffic.jsonl.gz", "rt") as f:
        rows = [json.loads(line) for line in f]
    crash = collided(folder / "traffic/cells/best-hours")
    for h in json.loads((folder / "results.json").read_text())["hours"]:
        stream = [r for r in rows if r[1].startswith(h["stream"] + "-")]
        seqs = collections.defaultdict(list)
        for k, r in enumerate(stream):
            seqs[r[1]].append((k, r[4], r[2]))
        found = [
            (seq[i][0] / 36000, seq[i][2], onset, crash.get(agent))
            for agent, seq in seqs.items()
            for i, onset in stalls(np.array([v for _, v, _ in seq]))
        ]
        alarms = {c: v["alarms"] for c, v in h["by_command"].items() if v["alarms"]}
        print(
            f"\n{h['stream']} ({h['simulated_hours']} h): alarms by command {alarms}, false-alarm hours "
            f"{h['false_alarm_hours']}; stalls (hour, command, onset m/s², collision in the episode):"
        )
        for t, c, onset, hit in sorted(found):
            print(f"  {t:6.3f} h  {c:<11} {onset:5.1f}  {hit}")


if __name__ == "__main__":
    main()
