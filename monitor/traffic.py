"""The traffic log's row: what the service's monitor was fed for one served frame.

The service (``SNCM_TRAFFIC_LOG``) writes one JSON list per frame; the evaluation's replay and the
benchmarks read it back with ``TrafficRow.parse``. The list is positional for size:
``[time, agent, command, steer, speed, digest]`` plus ``timestamp`` as a seventh field when the
client sent one (logs from before timestamps have six).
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

    def to_json(self) -> str:
        row = [self.time, self.agent, COMMAND_NAMES[self.command], self.steer, self.speed, self.digest]
        if self.timestamp is not None:
            row.append(self.timestamp)
        return json.dumps(row, separators=(", ", ": "))

    @classmethod
    def parse(cls, row: list) -> TrafficRow:
        """A row from its JSON list (six or seven fields); ValueError naming what is wrong."""
        if not isinstance(row, list) or len(row) not in (6, 7):
            raise ValueError(f"a traffic row is a list of 6 or 7 fields, got {str(row)[:80]}")
        t, agent, cmd, steer, speed, digest, *rest = row
        if cmd not in _INDEX:
            raise ValueError(f"unknown command {cmd!r} in a traffic row")
        return cls(t, agent, _INDEX[cmd], steer, speed, digest, rest[0] if rest else None)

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
        if self.timestamp is not None:
            row.append(round(self.timestamp, 4))
        return row


def read_traffic(path: Path) -> list[TrafficRow]:
    """Every row of a traffic log (``.jsonl`` or its packed ``.jsonl.gz``), in serving order."""
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as f:
        return [TrafficRow.parse(json.loads(line)) for line in f if line.strip()]
