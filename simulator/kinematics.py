"""Vehicle controls and the kinematic bicycle model (numpy only, no drawing).

The reference point is the centre of the car, midway between the axles (HighwayEnv's model, after
Rajamani): with slip angle ``beta = atan(tan(delta) / 2)`` the centre moves along ``heading + beta``
and the heading turns at ``2 v sin(beta) / L``. For one control step the steering angle and the
acceleration are constant, so the centre moves along an exact circular arc of curvature
``2 sin(beta) / L`` for the distance ``v dt + a dt^2 / 2``; there is no integration error, and a
constant steer gives a circle of radius ``L / (2 sin beta)`` exactly.

Units: metres, seconds, radians; speeds [m/s], accelerations [m/s^2].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sncm.errors import InvalidInputError

DT = 0.1  # [s] one simulation step: controls are applied at 10 Hz
WHEELBASE = 2.7  # [m]
CAR_LENGTH = 4.5  # [m]
CAR_WIDTH = 1.9  # [m]
CAR_HEIGHT = 1.5  # [m]
MAX_STEER_ANGLE = math.radians(35.0)  # [rad] front-wheel angle at steer = +-1
MAX_SPEED = 25.0  # [m/s] (90 km/h): the engine gives no force beyond
MAX_ACCEL = 3.5  # [m/s^2] at full throttle from rest
MAX_BRAKE = 8.0  # [m/s^2] at full brake
ROLLING = 0.15  # [m/s^2] rolling resistance
DRAG = 0.0012  # [1/m] air drag: deceleration DRAG * v^2


@dataclass(frozen=True)
class Control:
    """One step's controls: steer in [-1, 1] (negative = left, as CARLA), throttle and brake in [0, 1]."""

    steer: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0

    def __post_init__(self) -> None:
        for name, lo, hi in (("steer", -1.0, 1.0), ("throttle", 0.0, 1.0), ("brake", 0.0, 1.0)):
            v = getattr(self, name)
            if type(v) is float and lo <= v <= hi:  # the common case, kept cheap
                continue
            if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
                raise InvalidInputError(f"must be a number, got {v!r}", where=f"control.{name}")
            if not math.isfinite(v):
                raise InvalidInputError(f"must be finite, got {v}", where=f"control.{name}")
            if not lo - 1e-6 <= v <= hi + 1e-6:
                raise InvalidInputError(f"must be in [{lo}, {hi}], got {v}", where=f"control.{name}")
            object.__setattr__(self, name, float(min(max(v, lo), hi)))

    @classmethod
    def of(cls, value: object) -> Control:
        """A ``Control`` from a ``Control``, a mapping with steer/throttle/brake, or 3 numbers."""
        if isinstance(value, Control):
            return value
        if isinstance(value, dict):
            unknown = set(value) - {"steer", "throttle", "brake"}
            if unknown:
                raise InvalidInputError(f"unknown keys {sorted(unknown)}", where="control")
            return cls(**{k: value[k] for k in value})
        arr = np.asarray(value, dtype=np.float64).ravel()
        if arr.shape != (3,):
            raise InvalidInputError(
                f"expected [steer, throttle, brake], got shape {arr.shape}", where="control"
            )
        return cls(float(arr[0]), float(arr[1]), float(arr[2]))

    def as_array(self) -> np.ndarray:
        return np.array([self.steer, self.throttle, self.brake], dtype=np.float32)


@dataclass(frozen=True)
class VehicleParams:
    """Limits and resistances of the ego car (see the module constants for units)."""

    wheelbase: float = WHEELBASE
    length: float = CAR_LENGTH
    width: float = CAR_WIDTH
    max_steer_angle: float = MAX_STEER_ANGLE
    max_speed: float = MAX_SPEED
    max_accel: float = MAX_ACCEL
    max_brake: float = MAX_BRAKE
    rolling: float = ROLLING
    drag: float = DRAG

    def __post_init__(self) -> None:
        for name in (
            "wheelbase",
            "length",
            "width",
            "max_steer_angle",
            "max_speed",
            "max_accel",
            "max_brake",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"VehicleParams.{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.max_steer_angle < math.pi / 2:
            raise ValueError(
                f"VehicleParams.max_steer_angle must be in (0, pi/2) rad, got {self.max_steer_angle}"
            )
        if self.rolling < 0 or self.drag < 0:
            raise ValueError("VehicleParams.rolling and .drag must be >= 0")


# The ego vehicles one can choose (``WorldConfig(vehicle="van")``, ``sncm-sim collect --vehicle van``).
# The van has a longer wheelbase and a smaller steering lock (tightest circle of its centre 6.0 m
# against the car's 4.1 m) and pulls away slower; its body is drawn and collides as the car's
# 4.5 m x 1.9 m box (``CAR_LENGTH``, ``CAR_WIDTH``), so only how it steers and accelerates differs.
VEHICLES: dict[str, VehicleParams] = {
    "car": VehicleParams(),
    "van": VehicleParams(wheelbase=3.3, max_steer_angle=math.radians(30.0), max_accel=2.8),
}


def vehicle_params(vehicle: str | VehicleParams) -> VehicleParams:
    """``VehicleParams`` for a name in ``VEHICLES`` (or the params themselves)."""
    if isinstance(vehicle, VehicleParams):
        return vehicle
    try:
        return VEHICLES[str(vehicle)]
    except KeyError:
        raise InvalidInputError(
            f"unknown vehicle {vehicle!r}; vehicles: {', '.join(VEHICLES)}", where="vehicle"
        ) from None


@dataclass
class VehicleState:
    """Pose of the car's centre and its speed: x, y [m], heading [rad], speed [m/s] (never negative)."""

    x: float
    y: float
    heading: float
    speed: float = 0.0
    steer_angle: float = 0.0  # [rad] front-wheel angle of the last step, > 0 = left

    def copy(self) -> VehicleState:
        return VehicleState(self.x, self.y, self.heading, self.speed, self.steer_angle)


def clip(value: float, lo: float, hi: float) -> float:
    """``value`` limited to [lo, hi] (a scalar ``np.clip`` costs ~10 us; this ~0.1 us)."""
    return lo if value < lo else hi if value > hi else float(value)


def steer_to_angle(steer: float, params: VehicleParams) -> float:
    """Front-wheel angle [rad] (> 0 = left) for a steer command in [-1, 1] (< 0 = left)."""
    return -clip(steer, -1.0, 1.0) * params.max_steer_angle


def angle_to_steer(angle: float, params: VehicleParams) -> float:
    """Inverse of ``steer_to_angle``, clipped to [-1, 1]."""
    return clip(-angle / params.max_steer_angle, -1.0, 1.0)


def acceleration(control: Control, speed: float, params: VehicleParams) -> float:
    """Longitudinal acceleration [m/s^2]: throttle force fading to zero at ``max_speed``, minus
    brake, rolling resistance and drag. A negative value at rest keeps the car at rest."""
    engine = control.throttle * params.max_accel * max(0.0, 1.0 - speed / params.max_speed)
    return engine - control.brake * params.max_brake - params.rolling - params.drag * speed * speed


def advance(
    state: VehicleState, steer_angle: float, accel: float, dt: float, wheelbase: float
) -> VehicleState:
    """The state after ``dt`` [s] with constant front-wheel angle [rad] and acceleration [m/s^2].

    Speed never goes negative (brakes stop the car, they do not reverse it)."""
    v0 = state.speed
    if accel < 0 and v0 + accel * dt < 0:  # stops within the step
        dist, v1 = v0 * (v0 / -accel) / 2, 0.0
    else:
        dist, v1 = v0 * dt + 0.5 * accel * dt * dt, v0 + accel * dt
    beta = math.atan(math.tan(steer_angle) / 2)
    kappa = 2 * math.sin(beta) / wheelbase
    theta = state.heading + beta  # direction of travel of the centre
    if abs(kappa) < 1e-12:
        x = state.x + dist * math.cos(theta)
        y = state.y + dist * math.sin(theta)
    else:
        x = state.x + (math.sin(theta + kappa * dist) - math.sin(theta)) / kappa
        y = state.y + (math.cos(theta) - math.cos(theta + kappa * dist)) / kappa
    heading = math.remainder(state.heading + kappa * dist, 2 * math.pi)
    return VehicleState(x, y, heading, v1, steer_angle)


def step_vehicle(
    state: VehicleState, control: Control, params: VehicleParams, dt: float = DT
) -> VehicleState:
    """Apply one control step to the ego car."""
    accel = acceleration(control, state.speed, params)
    new = advance(state, steer_to_angle(control.steer, params), accel, dt, params.wheelbase)
    new.speed = min(new.speed, params.max_speed)
    return new


def turn_radius(steer_angle: float, wheelbase: float = WHEELBASE) -> float:
    """Radius [m] of the circle the car's centre drives at a constant front-wheel angle."""
    beta = math.atan(math.tan(abs(steer_angle)) / 2)
    return math.inf if beta == 0 else wheelbase / (2 * math.sin(beta))


def footprint_offsets(length: float, width: float, nx: int = 3, ny: int = 2) -> np.ndarray:
    """(nx * ny, 2) sample points [m] spread over a car's rectangle, in the car's frame."""
    fx = (np.arange(nx) + 0.5) / nx - 0.5
    fy = (np.arange(ny) + 0.5) / ny - 0.5
    gx, gy = np.meshgrid(fx * length, fy * width)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def footprint(x: float, y: float, heading: float, offsets: np.ndarray) -> np.ndarray:
    """The car-frame ``offsets`` (K, 2) placed at pose (x [m], y [m], heading [rad]) in the world."""
    c, s = math.cos(heading), math.sin(heading)
    return offsets @ np.array([[c, s], [-s, c]]) + (x, y)
