"""Frame, speed and action conventions shared by every part (docs/architecture.md "Shared contracts")."""

from __future__ import annotations

import math

import numpy as np

from sncm.errors import InvalidInputError

FRAME_HEIGHT = 88  # [px]
FRAME_WIDTH = 200  # [px]
FRAME_CHANNELS = 3  # RGB
FRAME_SHAPE = (FRAME_HEIGHT, FRAME_WIDTH, FRAME_CHANNELS)  # HWC, as CIL's HDF5 `rgb` stores it
FRAME_DTYPE = np.uint8
FRAME_NBYTES = FRAME_HEIGHT * FRAME_WIDTH * FRAME_CHANNELS

# The CIL camera rig of CoRL2017 (CARLA 0.8) that produced these frames: an 800x600 image, FOV 100 deg,
# 2 m ahead of the car's centre, 1.4 m up, pitched 15 deg down; rows 115..510 kept, resized to 88x200.
RIG_SOURCE_WIDTH, RIG_SOURCE_HEIGHT = 800, 600  # [px]
RIG_FOV_DEG = 100.0
RIG_FORWARD_M, RIG_HEIGHT_M = 2.0, 1.4
RIG_PITCH_DEG = -15.0  # negative looks down
RIG_CROP_ROWS = (115, 510)  # CIL's image_cut

KMH_PER_MS = 3.6
MAX_SPEED_KMH = 90.0  # CIL's data holds a few frames above this; they are clamped on read
MAX_SPEED_MS = MAX_SPEED_KMH / KMH_PER_MS  # [m/s] = 25

# Action layout [steer, throttle, brake]; steer < 0 is left, as CARLA.
ACTION_NAMES = ("steer", "throttle", "brake")
STEER, THROTTLE, BRAKE = 0, 1, 2
ACTION_LOW = np.array([-1.0, 0.0, 0.0], dtype=np.float32)
ACTION_HIGH = np.array([1.0, 1.0, 1.0], dtype=np.float32)

# Graph tensor names (bundle contract).
INPUT_IMAGE = "image"  # uint8 [B, 88, 200, 3]
INPUT_SPEED = "speed"  # float32 [B, 1], m/s
FEATURES = "features"  # float32 [B, F]; perception output and branch input
OUTPUT_ACTION = "action"  # float32 [B, 3]
# float32 [B, 1] m/s: CIL's speed head, an optional second perception output (bundles of models
# trained with a speed head); the driving agent's avoid-stopping rule reads it
PREDICTED_SPEED = "predicted_speed"


def validate_frame(frame: np.ndarray, where: str = "frame") -> np.ndarray:
    """Return ``frame`` as a contiguous uint8 (88, 200, 3) array or raise ``InvalidInputError``."""
    arr = np.asarray(frame)
    if arr.shape != FRAME_SHAPE:
        raise InvalidInputError(
            f"expected shape {FRAME_SHAPE} (H, W, RGB), got {tuple(arr.shape)}", where=where
        )
    if arr.dtype != FRAME_DTYPE:
        raise InvalidInputError(f"expected dtype uint8, got {arr.dtype}", where=where)
    return np.ascontiguousarray(arr)


def _short(value: object, n: int = 40) -> str:
    """``repr`` cut to ``n`` characters: error messages echo what was sent, never megabytes of it."""
    text = repr(value)
    return text if len(text) <= n else text[: n - 1] + "…"


def validate_speed(speed: object, where: str = "speed") -> float:
    """Return a finite, non-negative speed in m/s or raise ``InvalidInputError``."""
    if isinstance(speed, bool):
        raise InvalidInputError("must be a number in m/s, got a boolean", where=where)
    try:
        v = float(speed)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        raise InvalidInputError(f"must be a number in m/s, got {_short(speed)}", where=where) from None
    if not math.isfinite(v):
        raise InvalidInputError(f"must be finite, got {v}", where=where)
    if v < 0:
        raise InvalidInputError(f"must be >= 0 m/s, got {v}", where=where)
    return v


MAX_TIMESTAMP_S = 1e9  # [s] ~32 years of simulation: anything larger is a unit bug (ms or ns sent as s)


def validate_timestamp(value: object, where: str = "timestamp") -> float:
    """A frame's simulation time [s]: a finite number in [0, MAX_TIMESTAMP_S], or ``InvalidInputError``."""
    if isinstance(value, bool):
        raise InvalidInputError("must be a number of seconds, got a boolean", where=where)
    try:
        t = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        raise InvalidInputError(f"must be a number of seconds, got {_short(value)}", where=where) from None
    if not math.isfinite(t) or not 0 <= t <= MAX_TIMESTAMP_S:
        raise InvalidInputError(f"must be finite seconds in [0, {MAX_TIMESTAMP_S:g}], got {t}", where=where)
    return t


MAX_ROUTE_HEADING_DEG = 360.0  # [deg] a heading change summed along the route, not wrapped


def validate_route_heading(value: object, where: str = "route_heading_deg") -> float:
    """A route hint: the planned heading change [deg] over the current command's stretch, summed along
    the route (not wrapped: a roundabout's left to its third exit is about +270), a finite number in
    [-360, 360] (> 0 = left), or ``InvalidInputError``."""
    if isinstance(value, bool):
        raise InvalidInputError("must be a number of degrees, got a boolean", where=where)
    try:
        h = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        raise InvalidInputError(f"must be a number of degrees, got {_short(value)}", where=where) from None
    if not math.isfinite(h) or abs(h) > MAX_ROUTE_HEADING_DEG:
        raise InvalidInputError(
            f"must be finite degrees in [-{MAX_ROUTE_HEADING_DEG:g}, {MAX_ROUTE_HEADING_DEG:g}] (> 0 = left), "
            f"got {h}",
            where=where,
        )
    return h


def cil_speed_to_ms(speed_kmh: np.ndarray) -> tuple[np.ndarray, int]:
    """Convert CIL column-10 speeds (km/h) to m/s, clamped to [0, 25].

    Returns the speeds and how many values had to be clamped (negative or above 90 km/h), so a
    reader can count what the data held rather than crash on it.
    """
    kmh = np.asarray(speed_kmh, dtype=np.float32)
    bad = ~np.isfinite(kmh)
    kmh = np.where(bad, 0.0, kmh)
    out_of_range = (kmh < 0) | (kmh > MAX_SPEED_KMH)
    clamped = np.clip(kmh, 0.0, MAX_SPEED_KMH) / KMH_PER_MS
    return clamped.astype(np.float32), int(out_of_range.sum() + bad.sum())
