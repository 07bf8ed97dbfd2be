"""The monitor evaluation's records: the served traffic read back and replayed through ``sncm.monitor``.

The service's monitor is deterministic given what it is fed (command, steer, speed, agent, whether
the frame repeats the agent's previous one, the time, the client's timestamp and route hint), and the service logs
exactly that per frame (``sncm.monitor.TrafficRow``). So a stream's traffic is replayed through
``sncm.monitor.PassageMonitor`` — the code the service runs — with the reference of the entry's
bundle, and gives the verdicts the live ``/monitor`` gave.
"""

from __future__ import annotations

import gzip
import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

from sncm.monitor import IntakeRules, MonitorReference, PassageMonitor, RepeatTracker, TrafficRow

TRAFFIC_FILE, PACKED_TRAFFIC, SERVED_REFERENCE = "traffic.jsonl", "traffic.jsonl.gz", "served_reference.json"
GAP_S = IntakeRules.gap_s  # the service's default SNCM_MONITOR_PASSAGE_GAP_S, which the panel was served with


@dataclass(frozen=True)
class Fed:
    """One row as the monitor is fed it: the logged row and whether it repeats its agent's frame."""

    time: float
    agent: str
    command: int
    steer: float
    speed: float
    repeated: bool
    timestamp: float | None = None
    hint: float | None = None  # [deg] the client's route hint (route_heading_deg), when sent


def read_jsonl(path: Path) -> list:
    """The rows of a JSON-lines file, or of its packed ``.gz`` twin; [] when neither exists."""
    if not path.exists() and path.suffix != ".gz" and path.with_name(path.name + ".gz").exists():
        path = path.with_name(path.name + ".gz")
    if not path.exists():
        return []
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as f:
        return [json.loads(line) for line in f if line.strip()]


def traffic_rows(cell_dir: Path, hints: bool = True) -> list[Fed]:
    """Every served frame of an entry, in serving order, through the intake's repeated-frame rule
    (from the service's ``traffic.jsonl``, or the packed ``traffic.jsonl.gz``); ``hints=False`` drops
    the route hints the client sent (the same traffic judged as if it had sent none)."""
    path = cell_dir / TRAFFIC_FILE
    if not path.exists() and (cell_dir / PACKED_TRAFFIC).exists():
        path = cell_dir / PACKED_TRAFFIC
    repeats = RepeatTracker()
    out = []
    for raw in read_jsonl(path):
        r = TrafficRow.parse(raw)
        out.append(
            Fed(
                r.time,
                r.agent,
                r.command,
                r.steer,
                r.speed,
                repeats.repeated(r.agent, r.digest),
                r.timestamp,
                r.hint if hints else None,
            )
        )
    return out


def replay(
    rows: list[Fed],
    reference: MonitorReference | None,
    *,
    resets: tuple[float, ...] = (),
    alarm_reset: bool = False,
    end: float = math.inf,
) -> tuple[list[dict], PassageMonitor]:
    """Feed ``rows`` to a fresh ``PassageMonitor``; returns every complete passage (its judgement and
    its command's verdict right after it) and the monitor.

    ``resets``: times at which the monitor starts again (the live ``/monitor/reset`` calls);
    ``alarm_reset``: a command's windows start again after each alarm (the hours streams);
    ``end``: the time the state is read at (passages idle for the gap by then are closed)."""
    pm = PassageMonitor(reference, gap_s=GAP_S)
    out: list[dict] = []

    def note(j) -> None:
        v = pm.verdict(j.command)
        out.append(
            {
                **j.to_dict(),
                "state": v.state,
                "unlike_in_window": v.steering.flagged,
                "interrupted_in_window": v.interrupted.flagged,
            }
        )
        if alarm_reset and v.state == "not_followed":
            pm.restart(j.command)

    pm.listener = note
    pending = sorted(resets)
    for r in rows:
        while pending and r.time >= pending[0]:
            pm.reset()  # as the live reset: open passages are dropped
            pending.pop(0)
        pm.feed(r.command, r.steer, r.speed, r.agent, r.repeated, r.time, r.timestamp, r.hint)
    pm.close_idle(end)
    return out, pm


def load_reference(path: Path) -> MonitorReference | None:
    """A reference file (a manifest's ``monitor`` or a ``served_reference.json``), upgraded and typed."""
    raw = json.loads(path.read_text())
    raw = raw.get("monitor") if "format_version" in raw else raw
    return None if raw is None else MonitorReference.model_validate(raw)


def bundle_path(panel_dir: Path | list[Path], name: str) -> Path:
    """A panel bundle's folder: ``<dir>/bundles/<name>`` in the first of the panel folders that has it
    (several: an experiment's export stages, each holding some of the bundles), else in the first."""
    dirs = [Path(d) for d in panel_dir] if isinstance(panel_dir, list | tuple) else [Path(panel_dir)]
    found = [d / "bundles" / name for d in dirs if (d / "bundles" / name / "manifest.json").exists()]
    return (found or [dirs[0] / "bundles" / name])[0]


def served_reference(cell_dir: Path, panel_dir: Path | list[Path], bundle: str) -> MonitorReference | None:
    """The reference the entry's service ran with: its bundle's, or the packed copy beside the traffic."""
    manifest = bundle_path(panel_dir, bundle) / "manifest.json"
    if manifest.exists():
        return load_reference(manifest)
    if (cell_dir / SERVED_REFERENCE).exists():
        return load_reference(cell_dir / SERVED_REFERENCE)
    return None


def _pack_traffic(src: Path, dest: Path) -> None:
    with src.open() as fin, gzip.open(dest, "wt", compresslevel=9) as fout:
        for line in fin:
            if line.strip():
                fout.write(
                    json.dumps(TrafficRow.parse(json.loads(line)).packed(), separators=(",", ":")) + "\n"
                )


def pack(out: Path, panel_dir: Path | list[Path], dest: Path) -> list[str]:
    """Copy every finished entry's records under ``out/cells`` to ``dest/cells`` in a form to commit:
    the traffic log gzipped and rounded (``TrafficRow.packed``), the probe and episode records, the
    live views, meta and the served reference (as served: the bundle manifest's own JSON). ``report
    --out dest`` then scores them without the panel's bundles. Returns the entries packed."""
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
        _pack_traffic(src / TRAFFIC_FILE, to / PACKED_TRAFFIC)
        manifest = bundle_path(panel_dir, meta["bundle"]) / "manifest.json"
        if manifest.exists():
            ref = json.loads(manifest.read_text()).get("monitor")
            if ref is not None:
                (to / SERVED_REFERENCE).write_text(json.dumps(ref))
        elif (src / SERVED_REFERENCE).exists():
            shutil.copyfile(src / SERVED_REFERENCE, to / SERVED_REFERENCE)
        done.append(src.name)
    return done
