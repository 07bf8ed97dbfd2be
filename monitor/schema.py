"""The typed reference the manifest stores (``MonitorReference``) and ``upgrade`` for older ones.

A reference is built once (``sncm.monitor.reference.build_reference``), stored in the bundle's
manifest, and read by the service and the evaluation's replay as this same type: nothing re-reads it
with fallbacks. References written before the typed form (manifest format 3, and the evaluation's
``served_reference.json`` copies of them) lack fields that came later; ``upgrade`` fills each with
the value that reproduces how the service of the time judged (e.g. no "stuck after", every piece of
a stop counted, the simulator's vehicle), in one place.
"""

from __future__ import annotations

import copy
import math
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from sncm.commands import COMMAND_NAMES
from sncm.monitor.reference_config import ReferenceConfig
from sncm.monitor.rules import FEATURES, PassageRules

REFERENCE_FORMAT = 4  # the manifest format that first stored this typed reference
# what a field that came later means in a reference from before it (format 3): the service then did not
# judge it, so the upgraded reference does not either
_LEGACY_RULES = {"stuck_after_frames": -1, "one_stop_once": False}
_LEGACY_CONFIG = {"shift_yaw_share": 0.0, "heading_only": [], "hole_width": 0.0, "combined": False}
_DROPPED_CONFIG = ("shift_yaw_deg",)  # a design knob one exploration wrote and no service ever read
UNBOUNDED = (-math.inf, math.inf)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class CommandReference(_Strict):
    """One command's demonstration passages: the features' intervals and the alarm counts."""

    passages: int = Field(ge=0)  # judged demonstration passages
    episodes: int = Field(ge=0)
    bounds: dict[str, list[float]] | None  # feature -> [lo, hi]; None: too few passages (uncalibrated)
    unlike_out_of_sample: int = Field(default=0, ge=0)
    unlike_rate_upper: float = Field(default=1.0, ge=0, le=1)
    alarm: int | None = Field(default=None, ge=2)  # None: no steering verdict for the command
    interrupted: int = Field(default=0, ge=0)  # demonstration passages frozen, stalled or unfinished
    interrupted_of: int = Field(default=0, ge=0)
    interrupted_rate_upper: float = Field(default=1.0, ge=0, le=1)
    interrupted_alarm: int | None = Field(default=None, ge=2)  # None: interruptions are normal here
    combined: int = Field(default=0, ge=0)  # unlike or interrupted
    combined_of: int = Field(default=0, ge=0)
    combined_rate_upper: float = Field(default=1.0, ge=0, le=1)
    combined_alarm: int | None = Field(default=None, ge=2)  # None: no combined verdict
    quantiles: dict[str, list[float]] = Field(default_factory=dict)
    turn_quantiles: list[float] | None = None  # left / right: 101 quantiles of the commanded-direction peak
    turn_yaw_mean: float | None = None  # left / right: mean heading change toward the command [deg]
    judged_on: list[str] | None = None  # the features a passage is judged on (None: every one in bounds)
    yaw_holes: list[list[float]] = Field(default_factory=list)  # heading-change bands [deg] none fell in
    # the route hint (junction commands): the allowed |implied - hinted heading change| [deg] from the
    # demonstrations' residuals (None: they record no orientation; the config's hint_default_deg), the
    # passages it came from, and how many of them missed it out of sample (tolerance from other folds)
    hint_tolerance_deg: float | None = Field(default=None, gt=0)
    hint_passages: int = Field(default=0, ge=0)
    hint_unlike_out_of_sample: int = Field(default=0, ge=0)

    @model_validator(mode="after")
    def _bounds(self) -> CommandReference:
        for h in self.yaw_holes:
            if len(h) != 2 or not all(math.isfinite(x) for x in h) or h[0] >= h[1]:
                raise ValueError(f"yaw_holes must be finite [lo, hi] bands with lo < hi, got {h}")
        if self.bounds is not None:
            if set(self.bounds) - {"yaw_deg"} != {"peak_left", "peak_right"}:
                raise ValueError(
                    f"bounds must name peak_left, peak_right (and yaw_deg), got {sorted(self.bounds)}"
                )
            for k, b in self.bounds.items():
                if len(b) != 2 or not all(math.isfinite(x) for x in b) or b[0] > b[1]:
                    raise ValueError(f"bounds[{k!r}] must be a finite [lo, hi] with lo <= hi, got {b}")
            if self.alarm is None:
                raise ValueError("a command with bounds needs its alarm count")
        return self

    @property
    def calibrated(self) -> bool:
        return self.bounds is not None

    def bounds_array(self) -> np.ndarray | None:
        """(3, 2) [feature, lo/hi]; a feature the command is not judged on (or a reference without the
        heading change does not bound) is unbounded. None when uncalibrated."""
        if self.bounds is None:
            return None
        on = self.judged_on or list(FEATURES)
        rows = [self.bounds.get(k, UNBOUNDED) if k in on else UNBOUNDED for k in FEATURES]
        return np.array(rows, dtype=np.float64)

    def heading_reference(self) -> float | None:
        """The demonstrations' mean heading change toward a turn command [deg] (the heading shift test)."""
        return self.turn_yaw_mean if self.calibrated else None

    def turn_quantile_array(self) -> np.ndarray | None:
        if self.turn_quantiles is None or not self.calibrated:
            return None
        return np.asarray(self.turn_quantiles, dtype=np.float64)


class MonitorReference(_Strict):
    """The monitor's reference (``build_reference``): what following looks like, per command."""

    format: Literal[4] = REFERENCE_FORMAT
    method: Literal["expert_passages"]
    rules: PassageRules
    config: ReferenceConfig
    window: int = Field(ge=1)  # judged passages per command a verdict looks at
    min_passages: int = Field(ge=1)
    commands: dict[str, CommandReference]
    source: dict[str, Any] = Field(default_factory=dict)  # the demonstrations: folder name, files, frames
    # where rules.wheelbase / max_steer_deg / frame_s come from: the demonstrations' files, or the
    # embedded simulator's car for demonstrations that do not say (and every reference before format 4)
    vehicle_source: Literal["demonstrations", "default"]

    @model_validator(mode="before")
    @classmethod
    def _upgrade(cls, data: Any) -> Any:
        return upgrade(data) if isinstance(data, dict) else data

    @field_validator("commands")
    @classmethod
    def _every_command(cls, v: dict[str, CommandReference]) -> dict[str, CommandReference]:
        if set(v) != set(COMMAND_NAMES):
            raise ValueError(f"commands must name exactly {list(COMMAND_NAMES)}, got {sorted(v)}")
        return v

    @model_validator(mode="after")
    def _window(self) -> MonitorReference:
        if self.min_passages > self.window:
            raise ValueError(f"min_passages {self.min_passages} exceeds the window of {self.window}")
        for name, c in self.commands.items():
            if c.bounds is not None and max(c.alarm or 0, c.interrupted_alarm or 0) > self.window:
                raise ValueError(
                    f"commands[{name!r}]: an alarm count above the window ({self.window}) never fires"
                )
        return self

    def command(self, index: int) -> CommandReference:
        return self.commands[COMMAND_NAMES[index]]

    def to_json(self) -> dict:
        """Plain JSON types (the manifest's ``monitor``; tuples as lists)."""
        return self.model_dump(mode="json")


def upgrade(raw: dict) -> dict:
    """A reference of any format as format 4 (a copy): the fields that came later get the values
    the service of its time judged with. A format-4 reference is returned as it is."""
    if raw.get("format") == REFERENCE_FORMAT:
        return raw
    if "format" in raw:
        raise ValueError(
            f"monitor reference format {raw['format']!r}: this sncm reads 3 and {REFERENCE_FORMAT}"
        )
    out = copy.deepcopy(raw)
    out["format"] = REFERENCE_FORMAT
    out["rules"] = {**_LEGACY_RULES, **out.get("rules", {})}
    config = {**_LEGACY_CONFIG, **out.get("config", {})}
    for k in _DROPPED_CONFIG:
        config.pop(k, None)
    out["config"] = config
    out.setdefault("vehicle_source", "default")
    return out
