"""Every evaluation's per-unit records: one typed row per episode (``sncm-bench``, NoCrash) or
probe (the junction test), written and read by this module only.

A results folder keeps its records beside its summary (``episodes.jsonl``, ``probes.jsonl``; a
``.gz`` twin is read the same way), so every table and interval of a report can be recomputed
from them (``sncm-bench report DIR``, ``sncm-bench junctions report DIR``). The layout is the one
the monitor's evaluation uses for its cells and passages: JSON Lines, one object per unit, its
identifiers first (task or junction, condition, town, weather, seed, start, goal, command), then
its outcome and every metric a report reads.

Rows are built only by the dataclasses here (``EpisodeRecord``, ``ProbeRecord``) and parsed back
by ``read_records``, which refuses a row with a missing or unknown field and names the file and
line: a renamed field fails where it is read, never silently as a default. Fields added after a
record kind's first version have defaults, so older files still load (``None`` = not recorded).
"""

from __future__ import annotations

import dataclasses
import gzip
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from sncm.errors import InvalidInputError


class RecordError(InvalidInputError):
    """A records file that cannot be read as its kind: unreadable, or a row with wrong fields."""


@dataclass(frozen=True)
class _Record:
    KIND: ClassVar[str] = ""

    def to_row(self) -> dict:
        """The JSON object stored for this record (``record`` names its kind)."""
        return {"record": self.KIND, **dataclasses.asdict(self)}

    @classmethod
    def from_row(cls, row: dict, where: str = "") -> _Record:
        """Parse a stored row; a missing or unknown field is a ``RecordError`` naming ``where``."""
        if not isinstance(row, dict):
            raise RecordError(f"a {cls.KIND} record must be a JSON object", where=where)
        row = dict(row)
        kind = row.pop("record", cls.KIND)
        if kind != cls.KIND:
            raise RecordError(f"a {kind!r} record where {cls.KIND!r} records were expected", where=where)
        names = {f.name for f in dataclasses.fields(cls)}
        required = {
            f.name
            for f in dataclasses.fields(cls)
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        }
        unknown, missing = sorted(set(row) - names), sorted(required - set(row))
        if unknown or missing:
            raise RecordError(
                f"{cls.KIND} record with unknown fields {unknown} / missing fields {missing}", where=where
            )
        return cls(**row)

    def with_run_key(self, run_key: str | None) -> _Record:
        return dataclasses.replace(self, run_key=run_key)

    def with_agent(self, agent: str | None) -> _Record:
        return dataclasses.replace(self, agent=agent)


@dataclass(frozen=True)
class EpisodeRecord(_Record):
    """One finished CoRL2017 (or NoCrash) episode. Lengths [m], times [s].

    ``ended``: goal, timeout or collision; ``junctions``: each passage as {node, kind, command,
    exit}; ``planned_junctions``: T/X junctions of the route planned at the start."""

    KIND: ClassVar[str] = "episode"
    id: str
    fingerprint: str
    policy: str
    condition: str
    task: str
    town: str
    weather: int
    index: int
    success: bool
    ended: str
    completion: float
    time_s: float
    steps: int
    time_budget_s: float
    route_length_m: float
    distance_m: float
    distance_to_goal_m: float
    collisions: dict
    infractions: dict
    junctions: list
    planned_junctions: int | None
    replans: int
    wall_s: float
    run_key: str | None = None
    agent: str | None = None  # the agent id sent with /act (the monitor's evaluation links rows by it)
    # added with the records issue (older rows: None)
    seed: int | None = None
    start: int | None = None
    goal: int | None = None
    n_vehicles: int | None = None
    n_pedestrians: int | None = None
    # added with NoCrash (older rows: None): the collision that ended the episode ({kind, speed_ms
    # before the impact, intensity [kg m/s]}) and the repetition (its traffic seed is base + r)
    impact: dict | None = None
    repetition: int | None = None


@dataclass(frozen=True)
class ProbeRecord(_Record):
    """One junction-test probe: one approach, one command, one weather. ``outcome``: followed,
    wrong_exit, off_road or no_exit; ``ended``: past_exit, collision, bypassed or timeout."""

    KIND: ClassVar[str] = "probe"
    id: str
    fingerprint: str
    policy: str
    condition: str
    town: str
    weather: int
    node: str
    kind: str
    approach: str
    command: str
    expected_exit: str
    exit: str
    outcome: str
    followed: bool
    lane_kept: bool
    ended: str
    entered_junction: bool
    infractions: dict
    commands_given: list
    collisions: dict
    time_s: float
    steps: int
    wall_s: float
    run_key: str | None = None
    agent: str | None = None  # the agent id sent with /act (the monitor's evaluation links rows by it)
    # added with the records issue (older rows: None)
    seed: int | None = None
    start: list = field(default=None)  # [lane piece, s along it]
    goal: list = field(default=None)
    angle_deg: float | None = None  # network towns: heading change entry -> exit lane [deg, > 0 left]


KINDS: dict[str, type[_Record]] = {EpisodeRecord.KIND: EpisodeRecord, ProbeRecord.KIND: ProbeRecord}


def _open(path: Path, mode: str):
    return gzip.open(path, mode + "t") if path.suffix == ".gz" else path.open(mode)


def resolve(path: Path) -> Path:
    """``path``, or its ``.gz`` twin when only that exists (committed records may be compressed)."""
    path = Path(path)
    gz = path.with_name(path.name + ".gz")
    return gz if not path.exists() and gz.exists() else path


def read_rows(path: Path, kind: type[_Record]) -> list[dict]:
    """The rows of a records file, each checked against ``kind`` (a torn last line from an interrupted
    run is dropped; any other bad line is a ``RecordError`` naming the file and line)."""
    return [r.to_row() for r in read_records(path, kind)]


def read_records(path: Path, kind: type[_Record]) -> list:
    """The records of a JSON Lines file (plain or ``.gz``) as ``kind`` instances."""
    path = resolve(path)
    if not path.exists():
        return []
    try:
        with _open(path, "r") as fh:
            lines = fh.read().splitlines()
    except (OSError, EOFError, UnicodeDecodeError) as exc:
        raise RecordError(f"cannot read: {exc}", where=str(path)) from None
    out = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            if n == len(lines):  # the process died mid-write: that unit simply runs again
                continue
            raise RecordError(f"line {n} is not JSON", where=str(path)) from None
        out.append(kind.from_row(row, where=f"{path}:{n}"))
    return out


def belonging_to(rows: list[dict], specs: list) -> list[dict]:
    """The rows (in ``specs`` order) of the episodes or probes ``specs`` describe: same id and the
    same spec fingerprint (a row from another protocol or seed under the same id is left out)."""
    by_id = {r["id"]: r for r in rows}
    return [
        by_id[sp.id] for sp in specs if sp.id in by_id and by_id[sp.id]["fingerprint"] == sp.fingerprint()
    ]


def append(fh, record: _Record) -> None:
    """Write one record as a line and flush (an interrupted run loses at most the line being written)."""
    fh.write(json.dumps(record.to_row()) + "\n")
    fh.flush()


def write_records(path: Path, records: list[_Record]) -> Path:
    """All of ``records`` to ``path`` (``.gz`` compresses), replacing it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _open(path, "w") as fh:
        for r in records:
            fh.write(json.dumps(r.to_row()) + "\n")
    return path


__all__ = [
    "KINDS",
    "EpisodeRecord",
    "ProbeRecord",
    "RecordError",
    "append",
    "belonging_to",
    "read_records",
    "read_rows",
    "resolve",
    "write_records",
]
