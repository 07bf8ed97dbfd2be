"""The traffic log's row: what the service's monitor was fed for one served frame.

The service (``SNCM_TRAFFIC_LOG``) writes one JSON list per frame; the evaluation's replay and the
benchmarks read it back with ``TrafficRow.parse``. The list is positional for size:
``[time, agent, command, steer, speed, digest]`` plus ``timestamp`` as a seventh field when the
client sent one (logs from before timestamps have six), and ``route_heading_deg`` (the route hint) as
an eighth when it sent that (the seventh then null where no timestamp came).
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path
from typing import NamedTuple

from sncm.commands import COMMAND_NAMES

_INDEX = {n: i for i, n in enumerate(COMMAND_NAMES)}


class TrafficRow(NamedTuple):
    """One served frame as the monitor saw it."""

    time: float  # [s] the service's clock when the frame was observed
    agent: str | None
    command: int  # branch index
    steer: float
    speed: float  # [m/s]
    digest: object  # the frame's hash (a repeated frame has its agent's previous digest)
    timestamp: float | None = None  # [s] the client's simulation time, when sent
    hint: float | None = None  # [deg] the client's route hint (route_heading_deg), when sent

    def _tail(self, timestamp, hint) -> list:
        """The optional fields: the timestamp (7th), then the hint (8th, the timestamp null if absent)."""
        if self.hint is not None:
            return [timestamp, hint]
        return [] if self.timestamp is None else [timestamp]

    def to_json(self) -> str:
        row = [self.time, self.agent, COMMAND_NAMES[self.command], self.steer, self.speed, self.digest]
        row += self._tail(self.timestamp, self.hint)
        return json.dumps(row, separators=(", ", ": "))

    @classmethod
    def parse(cls, row: list) -> TrafficRow:
        """A row from its JSON list (six to eight fields); ValueError naming what is wrong."""
        if not isinstance(row, list) or len(row) not in (6, 7, 8):
            raise ValueError(f"a traffic row is a list of 6 to 8 fields, got {str(row)[:80]}")
        t, agent, cmd, steer, speed, digest, *rest = row
        if cmd not in _INDEX:
            raise ValueError(f"unknown command {cmd!r} in a traffic row")
        rest += [None] * (2 - len(rest))
        return cls(t, agent, _INDEX[cmd], steer, speed, digest, rest[0], rest[1])

    def packed(self) -> list:
        """The row rounded for committing (time 1 ms, steer 1e-5, speed 1 mm/s, digest 12 hex digits)."""
        row = [
            round(self.time, 3),
            self.agent,
            COMMAND_NAMES[self.command],
            round(self.steer, 5),
            round(self.speed, 3),
            str(self.digest)[:12],
        ]
        stamp = None if self.timestamp is None else round(self.timestamp, 4)
        return row + self._tail(stamp, None if self.hint is None else round(self.hint, 3))


def read_traffic(path: Path) -> list[TrafficRow]:
    """Every row of a traffic log (``.jsonl`` or its packed ``.jsonl.gz``), in serving order."""
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as f:
        return [TrafficRow.parse(json.loads(line)) for line in f if line.strip()]
