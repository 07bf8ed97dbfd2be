"""A policy's raw action, post-processed as CIL does: the rules every driver here applies.

CIL's agent (``imitation_learning.py`` of the CoRL2017 release) changes the network's output in
three ways before it reaches the car; here each is a named, switchable setting
(``PostProcessConfig``), so a benchmark says exactly what it applied:

1. a brake below ``brake_threshold`` (0.1) is set to 0 ("to avoid fake braking");
2. the brake is dropped when the throttle exceeds it;
3. above ``speed_cap`` (10 m/s, "35 km/h") the throttle is cut unless the car brakes;
4. ``avoid_stopping``: when the car is slower than 2 m/s but the network's speed head predicts more
   than 3 m/s (the scene says "move"), the brake is dropped and the throttle raised by
   (5.6 − speed) / 25 — CIL's fix for a car that stops and never starts again. It needs a bundle
   whose model has the speed head (``predicted_speed`` in the /act answer); without one it does
   nothing.

The agent is simulator-neutral: ``act`` returns an ``Action``; ``sim_control`` turns it into the
embedded simulator's ``Control`` and ``sncm.clients.carla_agent.vehicle_control`` into CARLA's
``VehicleControl``. It lives in the core package so the simulator's DAgger collection
(``sncm.simulator.collect``) drives a policy exactly as ``sncm-bench`` does; ``sncm.clients.agent``
adds the HTTP policy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sncm.commands import Command, parse_command
from sncm.frame import MAX_SPEED_MS

CIL_BRAKE_THRESHOLD = 0.1  # brakes below this are noise (CIL)
CIL_SPEED_CAP = 10.0  # [m/s] = 36 km/h; CIL's comment says "35 km/h"
CIL_STOPPED_BELOW = 2.0  # [m/s] avoid_stopping: the car counts as stopped below this
CIL_SHOULD_MOVE_ABOVE = 3.0  # [m/s] ... and should move when the speed head predicts more than this
CIL_RESTART_TARGET = 5.6  # [m/s] throttle += (this - speed) / 25


@dataclass(frozen=True)
class Action:
    """steer in [-1, 1] (negative = left), throttle and brake in [0, 1]."""

    steer: float
    throttle: float
    brake: float

    @classmethod
    def clipped(cls, steer: float, throttle: float, brake: float) -> Action:
        """Clip to the action ranges; a non-finite value becomes the safe 0 (and the brake 1)."""
        s = float(np.clip(steer, -1.0, 1.0)) if math.isfinite(steer) else 0.0
        t = float(np.clip(throttle, 0.0, 1.0)) if math.isfinite(throttle) else 0.0
        b = float(np.clip(brake, 0.0, 1.0)) if math.isfinite(brake) else 1.0
        return cls(s, t, b)

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.steer, self.throttle, self.brake)


@dataclass(frozen=True)
class PostProcessConfig:
    """CIL's post-processing, each step switchable (``none()`` turns all off)."""

    brake_threshold: float = CIL_BRAKE_THRESHOLD  # brake < this -> 0; 0 disables
    drop_brake_when_throttle: bool = True  # throttle > brake -> brake = 0
    speed_cap: float | None = CIL_SPEED_CAP  # [m/s]; above it and not braking -> throttle 0; None disables
    avoid_stopping: bool = True  # CIL's restart rule (needs the speed head's prediction)

    def __post_init__(self) -> None:
        if not 0.0 <= self.brake_threshold <= 1.0:
            raise ValueError(
                f"PostProcessConfig.brake_threshold must be in [0, 1], got {self.brake_threshold}"
            )
        if self.speed_cap is not None and not self.speed_cap > 0:
            raise ValueError(f"PostProcessConfig.speed_cap must be > 0 m/s or None, got {self.speed_cap}")

    @classmethod
    def none(cls) -> PostProcessConfig:
        """The raw network output, unchanged (only clipped to the ranges)."""
        return cls(brake_threshold=0.0, drop_brake_when_throttle=False, speed_cap=None, avoid_stopping=False)

    def to_dict(self) -> dict:
        return {
            "brake_threshold": self.brake_threshold,
            "drop_brake_when_throttle": self.drop_brake_when_throttle,
            "speed_cap_ms": self.speed_cap,
            "avoid_stopping": self.avoid_stopping,
        }


def post_process(
    raw: Action, speed: float, cfg: PostProcessConfig, predicted_speed: float | None = None
) -> Action:
    """CIL's rules, in CIL's order, on a clipped action at ``speed`` [m/s] (``predicted_speed``: the
    speed head's, for ``avoid_stopping``)."""
    steer, throttle, brake = raw.as_tuple()
    if (
        cfg.avoid_stopping
        and predicted_speed is not None
        and speed < CIL_STOPPED_BELOW
        and predicted_speed > CIL_SHOULD_MOVE_ABOVE
    ):
        throttle = min(1.0, throttle + (CIL_RESTART_TARGET - speed) / MAX_SPEED_MS)
        brake = 0.0
    if brake < cfg.brake_threshold:
        brake = 0.0
    if cfg.drop_brake_when_throttle and throttle > brake:
        brake = 0.0
    if cfg.speed_cap is not None and speed > cfg.speed_cap and brake == 0.0:
        throttle = 0.0
    return Action(steer, throttle, brake)


class Policy(Protocol):
    """Anything that maps (frame, speed [m/s], command) to [steer, throttle, brake]."""

    def act(self, frame: np.ndarray, speed: float, command: Command) -> tuple[float, float, float]: ...


class DrivingAgent:
    """A policy plus post-processing: one ``act`` per simulation step."""

    def __init__(self, policy: Policy, post: PostProcessConfig | None = None) -> None:
        self.policy = policy
        self.post = post or PostProcessConfig()
        self.last_raw: Action | None = None

    def act(self, frame: np.ndarray, speed: float, command: object) -> Action:
        """The post-processed action for one frame (88, 200, 3) RGB at ``speed`` [m/s]."""
        cmd = parse_command(command)
        raw = Action.clipped(*(float(v) for v in self.policy.act(frame, float(speed), cmd)))
        self.last_raw = raw
        predicted = getattr(self.policy, "predicted_speed", None)
        return post_process(raw, float(speed), self.post, predicted)

    def sim_control(self, frame: np.ndarray, speed: float, command: object):
        """The embedded simulator's ``Control`` for this step."""
        from sncm.simulator.kinematics import Control

        a = self.act(frame, speed, command)
        return Control(a.steer, a.throttle, a.brake)
