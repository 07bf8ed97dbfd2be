"""How a passage is cut and measured: ``PassageRules``, the features, the implied heading change.

A *passage* is one agent's contiguous run of one command: it ends when the agent's command changes,
when the agent has sent nothing for ``IntakeRules.gap_s``, or after ``max_frames`` frames (a long
lane-following stretch is cut into pieces the reference is cut into too). A junction driven straight
under ``left`` is then one passage with no left turn in it, where in a frame histogram it is 40 frames
diluted among a thousand.

What is measured on a passage:

- frames slower than ``min_speed`` are *stationary* and frames identical to the agent's previous
  one are *repeated*; both are left out of the steering figures and counted;
- on the remaining (moving, fresh) frames in order, the steer is smoothed by a running mean of
  ``smooth_frames`` and the first two **features** are its peaks: ``peak_left`` = the largest
  smoothed left steer (-steer, at least 0) and ``peak_right`` = the largest smoothed right steer;
- the third feature, ``yaw_deg``, is the **implied heading change**: the served steer and the
  measured speed of every frame integrated through the vehicle's kinematic bicycle (``yaw_rate``:
  ``wheelbase``, front-wheel angle at full steer), in degrees, > 0 = to the left. Each frame is
  integrated over the interval since the agent's previous frame when the client sends timestamps,
  else over ``frame_s`` (the demonstrations' control period). ~+90 for a left turn driven
  through, ~0 for a straight crossing, whatever the junction's radius.

Frame counts (``min_frames``, ``stall_frames``, ``max_frames``, ``stuck_after_frames``,
``smooth_frames``) are frames at ``frame_s``: with timestamps a frame counts for its interval over
``frame_s`` (two frames at 20 Hz count as one at 10 Hz), so the rules mean the same seconds at any
control rate.

Every default of the monitor is written once, in this package: ``PassageRules`` here,
``ReferenceConfig`` (``sncm.monitor.reference``) and ``IntakeRules`` (``sncm.monitor.intake``);
the service's settings, the CLIs and the manifest read them (a test holds it).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

FEATURES = ("peak_left", "peak_right", "yaw_deg")
N_PEAKS = 2  # the first features are steer peaks (>= 0, the steer margin); the last is the heading change
FOLLOW_LANE = 0  # branch index: an episode normally ends under follow_lane, so it is never "unfinished"
LEFT = 1  # branch index of left (toward(): the heading change toward a turn command)
MAX_FRAME_WEIGHT = 5.0  # a timestamped frame counts for at most 5 frame periods (a client that skipped)
# Frame counts weighted by timestamps are sums of floats (0.1 s steps are not exact in binary): a count
# within this of a rule's threshold meets it. Integer counts (no timestamps) decide exactly as before.
COUNT_EPS = 1e-6


@dataclass(frozen=True)
class PassageRules:
    """How passages are cut and measured (stored in the reference; the service uses the bundle's)."""

    smooth_frames: int = 5  # running mean over this many frames before the peaks (0.5 s at 10 Hz)
    min_frames: int = 10  # moving fresh frames a passage needs for a steering judgement
    max_frames: int = 600  # a run of one command longer than this is cut (60 s at 10 Hz)
    min_speed: float = 0.5  # [m/s] slower frames are stationary
    stall_frames: int = 100  # stationary frames that make a passage stalled (10 s at 10 Hz)
    frozen_share: float = 0.5  # share of repeated frames that makes a passage frozen
    # a junction passage whose next passage stands still from this early on is the junction's fault
    # (-1: not judged, as references before it)
    stuck_after_frames: int = 30
    # One stop, one count: a passage that begins inside a stop already counted (its agent's previous
    # passage ended standing in a stall) is *carried*; the stationary frames before its first moving one
    # do not make it stalled or stuck at its start. False in references before it.
    one_stop_once: bool = True
    # The vehicle the served steer drives (the reference takes it from the demonstrations' files; these
    # are the embedded simulator's car, for demonstrations that do not say). A reference built for
    # another vehicle than the traffic's scales every yaw_deg by about the same factor.
    wheelbase: float = 2.7  # [m]
    max_steer_deg: float = 35.0  # [deg] front-wheel angle at steer = +-1
    frame_s: float = 0.1  # [s] the control period a frame without a timestamp is taken to last

    def __post_init__(self) -> None:
        if not 1 <= self.smooth_frames <= self.min_frames <= self.max_frames:
            raise ValueError(
                "PassageRules needs 1 <= smooth_frames <= min_frames <= max_frames, got "
                f"{self.smooth_frames}, {self.min_frames}, {self.max_frames}"
            )
        if self.min_speed < 0 or self.stall_frames < 1 or not 0 < self.frozen_share <= 1:
            raise ValueError(f"PassageRules: bad min_speed, stall_frames or frozen_share in {self}")
        if self.stuck_after_frames < -1:
            raise ValueError(f"PassageRules: stuck_after_frames must be >= -1, got {self.stuck_after_frames}")
        if not (self.wheelbase > 0 and 0 < self.max_steer_deg < 90 and self.frame_s > 0):
            raise ValueError(f"PassageRules: bad wheelbase, max_steer_deg or frame_s in {self}")

    def to_dict(self) -> dict:
        return asdict(self)


def peaks(steers: np.ndarray | list[float], smooth: int) -> tuple[float, float]:
    """(peak_left, peak_right) of a steer series: the extremes of its running mean over ``smooth``."""
    s = np.asarray(steers, dtype=np.float64)
    k = min(smooth, len(s))
    if k == 0:
        return 0.0, 0.0
    c = np.concatenate([[0.0], np.cumsum(s)])
    m = (c[k:] - c[:-k]) / k
    return max(0.0, float(-m.min())), max(0.0, float(m.max()))


def yaw_step(steer: float, speed: float, rules: PassageRules, dt: float | None = None) -> float:
    """Heading change [deg] (> 0 = left) of one frame: ``speed`` [m/s] for ``dt`` [s] (the rules'
    ``frame_s`` when None) under ``steer`` (< 0 = left), the centre-of-mass kinematic bicycle."""
    delta = -max(-1.0, min(1.0, steer)) * math.radians(rules.max_steer_deg)
    beta = math.atan(math.tan(delta) / 2)
    period = rules.frame_s if dt is None else dt
    return math.degrees(2 * math.sin(beta) / rules.wheelbase * max(speed, 0.0) * period)


def yaw_steps(steer: np.ndarray, speed: np.ndarray, rules: PassageRules, dt=None) -> np.ndarray:
    """``yaw_step`` of arrays (the demonstrations); ``dt``: per-frame intervals [s] or None."""
    delta = -np.clip(np.asarray(steer, np.float64), -1, 1) * math.radians(rules.max_steer_deg)
    beta = np.arctan(np.tan(delta) / 2)
    period = rules.frame_s if dt is None else np.asarray(dt, np.float64)
    return np.degrees(2 * np.sin(beta) / rules.wheelbase * np.maximum(speed, 0.0) * period)


def toward(command: int, yaw):
    """Heading change toward a turn command [deg]: yaw for left, -yaw for right."""
    return yaw if command == LEFT else -yaw
