"""Navigation commands: names, CIL codes, branch indices, and the mappings from other planners.

Branch index = CIL code - 2, in the order follow_lane, left, right, straight, everywhere (model
heads, graph names, metric labels). CIL's REACH_GOAL (0) maps to follow_lane explicitly; CARLA 0.9
``RoadOption`` values map as docs/architecture.md says. Anything else raises ``UnknownCommandError``.
"""

from __future__ import annotations

import math
import re
from enum import IntEnum
from numbers import Integral, Real

from sncm.errors import UnknownCommandError


class Command(IntEnum):
    """A navigation command; its integer value is the branch index."""

    FOLLOW_LANE = 0
    LEFT = 1
    RIGHT = 2
    STRAIGHT = 3

    @property
    def cil_code(self) -> int:
        return int(self) + 2

    @property
    def label(self) -> str:
        """The lower-case name used in APIs, graph files and metric labels."""
        return COMMAND_NAMES[int(self)]


COMMANDS: tuple[Command, ...] = tuple(Command)
COMMAND_NAMES: tuple[str, ...] = ("follow_lane", "left", "right", "straight")
N_COMMANDS = len(COMMAND_NAMES)
CIL_REACH_GOAL = 0
CIL_CODES: dict[str, int] = {name: i + 2 for i, name in enumerate(COMMAND_NAMES)}

# CARLA 0.9 agents.navigation.local_planner.RoadOption
ROAD_OPTION_TO_COMMAND: dict[int, Command] = {
    -1: Command.FOLLOW_LANE,  # VOID
    1: Command.LEFT,  # LEFT
    2: Command.RIGHT,  # RIGHT
    3: Command.STRAIGHT,  # STRAIGHT
    4: Command.FOLLOW_LANE,  # LANEFOLLOW
    5: Command.FOLLOW_LANE,  # CHANGELANELEFT
    6: Command.FOLLOW_LANE,  # CHANGELANERIGHT
}
ROAD_OPTION_NAMES: dict[str, int] = {
    "VOID": -1,
    "LEFT": 1,
    "RIGHT": 2,
    "STRAIGHT": 3,
    "LANEFOLLOW": 4,
    "CHANGELANELEFT": 5,
    "CHANGELANERIGHT": 6,
}

_BY_NAME = {name: Command(i) for i, name in enumerate(COMMAND_NAMES)}
_CODE_TEXT = re.compile(r"[+-]?[0-9]{1,6}")


def _short(value: object, n: int = 40) -> str:
    """``repr`` cut to ``n`` characters (error messages echo what was sent, never megabytes of it)."""
    text = repr(value)
    return text if len(text) <= n else text[: n - 1] + "…"


def _as_int_code(value: object, what: str) -> int:
    if isinstance(value, bool):
        raise UnknownCommandError(f"{what} must be a number, got a boolean {value!r}")
    if isinstance(value, Integral):
        return int(value)
    if isinstance(value, Real):
        f = float(value)
        if math.isfinite(f) and f.is_integer():
            return int(f)
    raise UnknownCommandError(f"{what} must be a whole number, got {_short(value)}")


def from_cil_code(code: object) -> Command:
    """Map a CIL high-level command (2..5, or 0 = REACH_GOAL) to a ``Command``.

    Accepts integral floats, as the HDF5 ``targets`` column stores them (``3.0``).
    """
    c = _as_int_code(code, "CIL command code")
    if c == CIL_REACH_GOAL:
        return Command.FOLLOW_LANE
    if 2 <= c <= 5:
        return Command(c - 2)
    raise UnknownCommandError(
        f"unknown CIL command code {c}: expected 2 (follow_lane), 3 (left), 4 (right), 5 (straight) "
        "or 0 (REACH_GOAL)"
    )


def from_road_option(option: object) -> Command:
    """Map a CARLA 0.9 ``RoadOption`` (enum member, its name, or its value) to a ``Command``."""
    name = getattr(option, "name", None)
    if isinstance(name, str) and name in ROAD_OPTION_NAMES:
        return ROAD_OPTION_TO_COMMAND[ROAD_OPTION_NAMES[name]]
    if isinstance(option, str):
        key = option.strip().upper()
        if key in ROAD_OPTION_NAMES:
            return ROAD_OPTION_TO_COMMAND[ROAD_OPTION_NAMES[key]]
        raise UnknownCommandError(
            f"unknown RoadOption {_short(option)}: expected one of {sorted(ROAD_OPTION_NAMES)}"
        )
    value = getattr(option, "value", option)
    v = _as_int_code(value, "RoadOption value")
    if v not in ROAD_OPTION_TO_COMMAND:
        raise UnknownCommandError(
            f"unknown RoadOption value {v}: expected one of {sorted(ROAD_OPTION_TO_COMMAND)}"
        )
    return ROAD_OPTION_TO_COMMAND[v]


def parse_command(value: object) -> Command:
    """Parse what an API caller sends: a ``Command``, a name (``"left"``) or a CIL code (``3``)."""
    if isinstance(value, Command):
        return value
    if isinstance(value, str):
        key = value.strip().lower()
        if key in _BY_NAME:
            return _BY_NAME[key]
        if _CODE_TEXT.fullmatch(key):  # ASCII digits only, a few of them: int() sees nothing exotic
            return from_cil_code(int(key))
        raise UnknownCommandError(
            f"unknown command {_short(value)}: expected one of {', '.join(COMMAND_NAMES)} or a CIL code 2..5"
        )
    return from_cil_code(value)
