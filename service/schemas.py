"""Request and response bodies of the JSON API (pydantic), and the batch of frames handlers pass on."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from sncm.commands import parse_command
from sncm.errors import InvalidInputError
from sncm.frame import MAX_ROUTE_HEADING_DEG, MAX_TIMESTAMP_S
from sncm.service.decode import ImageFormat
from sncm.service.errors import ValidationFailedError

MAX_AGENT_ID = 128  # [chars]
# [m/s] = 360 km/h: anything faster is a unit or encoding bug, and it would overflow float32 long before
# the graph's speed / 25 normalisation could mean anything
MAX_REQUEST_SPEED_MS = 100.0


def json_body(body: bytes, where: str = "body") -> object:
    """Parse a JSON body; ``InvalidInputError`` says why it is not JSON."""
    if not body:
        raise InvalidInputError("empty body; expected a JSON object", where=where)
    try:
        return json.loads(body)
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError, an integer of too many digits
        raise InvalidInputError(f"not valid JSON ({str(exc)[:120]})", where=where) from None
    except RecursionError:
        raise InvalidInputError("JSON nested too deeply", where=where) from None


class ActRequest(BaseModel):
    """One frame to act on."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"image": "<base64 PNG>", "speed": 5.2, "command": "left"}]},
    )

    image: str = Field(
        description="base64 of a PNG, a JPEG, or the raw 52800 bytes of an 88x200x3 uint8 HWC RGB frame "
        "(a data: URL prefix is allowed)",
    )
    speed: float = Field(
        ge=0,
        le=MAX_REQUEST_SPEED_MS,
        allow_inf_nan=False,
        description="vehicle speed [m/s], finite, 0 to 100",
    )
    command: str | int = Field(
        description="follow_lane, left, right, straight, or a CIL code 2..5 (0 = follow_lane)"
    )
    format: ImageFormat | None = Field(
        default=None, description="png, jpeg or raw; sniffed from the bytes when absent"
    )
    agent_id: str | None = Field(
        default=None,
        max_length=MAX_AGENT_ID,
        description="the vehicle (one per vehicle and episode): echoed back; the monitor's unit of traffic",
    )
    timestamp: float | None = Field(
        default=None,
        ge=0,
        le=MAX_TIMESTAMP_S,
        allow_inf_nan=False,
        description="the frame's simulation time [s], monotone per agent_id (equal allowed): the monitor "
        "integrates the heading change over the real interval between an agent's frames; without it the "
        "reference's frame period is assumed",
    )
    route_heading_deg: float | None = Field(
        default=None,
        ge=-MAX_ROUTE_HEADING_DEG,
        le=MAX_ROUTE_HEADING_DEG,
        allow_inf_nan=False,
        description="optional route hint: the heading change [deg, > 0 = left] the client's route plans "
        "over the current command's stretch (from where this command began to where it ends); junction "
        "commands only (ignored under follow_lane). The monitor then judges the passage on "
        "|implied heading change - hint| instead of the demonstrations' intervals",
    )

    @field_validator("command")
    @classmethod
    def _known_command(cls, v: str | int) -> str | int:
        parse_command(v)  # UnknownCommandError is a ValueError: pydantic reports it under `command`
        return v

    @field_validator("timestamp", "route_heading_deg", mode="before")
    @classmethod
    def _not_a_boolean(cls, v: object) -> object:
        if isinstance(v, bool):  # JSON true is not 1 s or 1 deg (the binary and OIP forms refuse it too)
            raise ValueError("must be a number, got a boolean")
        return v


class ActBatchRequest(BaseModel):
    """Many frames in one call; each is an ``ActRequest``."""

    model_config = ConfigDict(extra="forbid")

    frames: list[ActRequest] = Field(
        min_length=1, description="frames to act on, at most SNCM_MAX_REQUEST_FRAMES"
    )


class ActResponse(BaseModel):
    """The action for one frame, with the branch used and how well the steer fits the command."""

    steer: float = Field(description="[-1, 1], negative = left")
    throttle: float = Field(description="[0, 1]")
    brake: float = Field(description="[0, 1]")
    command: str = Field(description="the command the frame was routed by")
    command_code: int = Field(description="its CIL code (2..5)")
    branch: int = Field(description="branch index = CIL code - 2")
    consistency: float = Field(
        description="P(requested command | steer) under the bundle's priors with equal odds per command"
    )
    command_probabilities: dict[str, float] = Field(description="P(command | steer) for every command")
    model_version: str
    agent_id: str | None = None
    predicted_speed: float | None = Field(
        default=None,
        description="the speed [m/s] the network predicts from the image (CIL's speed head); null when the "
        "bundle's model has none. The driving agent's avoid-stopping rule reads it.",
    )


class ActBatchResponse(BaseModel):
    actions: list[ActResponse]
    model_version: str


class NotReady(BaseModel):
    """A readiness probe's answer when not ready (status 400, as the v2 protocol has it)."""

    ready: bool
    error: str
    name: str | None = None


class ReloadRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    bundle: str | None = Field(default=None, description="bundle directory; the configured one when absent")


class ErrorResponse(BaseModel):
    error: str
    details: list[dict] | None = None


@dataclass
class Frames:
    """Validated frames on their way to the batcher: (B, 88, 200, 3) uint8, (B,) m/s, (B,) branch indices."""

    images: np.ndarray
    speeds: np.ndarray
    commands: np.ndarray
    agent_ids: list[str | None] = field(default_factory=list)
    timestamps: list[float | None] | None = (
        None  # [s] per frame, the clients' simulation times (None: none sent)
    )
    hints: list[float | None] | None = None  # [deg] per frame, the route hints (None: none sent)

    def __len__(self) -> int:
        return len(self.commands)


def validate_body(model: type[BaseModel], obj: object) -> BaseModel:
    """``model.model_validate(obj)``, with a ``ValidationFailedError`` that names every bad field."""
    try:
        return model.model_validate(obj)
    except ValidationError as exc:
        details = [
            {
                "loc": ".".join(str(p) for p in e["loc"]) or "body",
                "msg": e["msg"].removeprefix("Value error, "),
            }
            for e in exc.errors()
        ]
        raise ValidationFailedError("; ".join(f"{d['loc']}: {d['msg']}" for d in details), details) from None
