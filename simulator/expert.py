"""The expert driver: pure pursuit on the route's lane centre line, a speed plan that slows for
turns and stops at the goal, braking for vehicles and pedestrians on the route ahead, and waiting
at the stop line until the junction is granted. Also CIL-style steering noise.

The expert reads the world's privileged state (route, traffic, junction claims); as a policy it
is ``Expert(world)(observation) -> Control``, so a benchmark can run it as its upper reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sncm.simulator.kinematics import CAR_LENGTH, CAR_WIDTH, Control, angle_to_steer, clip
from sncm.simulator.planner import Route
from sncm.simulator.traffic import STOP_LINE_OFFSET


@dataclass(frozen=True)
class ExpertConfig:
    """Speeds [m/s], accelerations [m/s^2], distances [m]."""

    cruise_speed: float = 7.5  # 27 km/h
    lateral_accel: float = 2.0  # sets the speed through turns
    comfort_brake: float = 2.5  # for turns, stop lines and the goal
    obstacle_brake: float = 4.0  # planned deceleration for something on the route ahead
    lookahead_base: float = 2.5  # pure-pursuit lookahead = base + gain * speed, clipped
    lookahead_gain: float = 0.45
    lookahead_range: tuple[float, float] = (3.0, 8.0)
    min_gap: float = 3.0  # bumper to bumper when stopped behind something
    scan_ahead: float = 30.0
    speed_gain: float = 2.0  # [1/s] acceleration per m/s of speed error
    reacts_to_traffic: bool = True  # False: no stop for cars or pedestrians ahead, no junction yield
    junction_speed: float | None = (
        None  # [m/s] cap through every junction (None: turns only, by lateral_accel)
    )

    def __post_init__(self) -> None:
        for name in (
            "cruise_speed",
            "lateral_accel",
            "comfort_brake",
            "obstacle_brake",
            "min_gap",
            "scan_ahead",
            "speed_gain",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"ExpertConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.junction_speed is not None and not self.junction_speed > 0:
            raise ValueError(f"ExpertConfig.junction_speed must be > 0, got {self.junction_speed}")
        lo, hi = self.lookahead_range
        if not 0 < lo <= hi:
            raise ValueError(
                f"ExpertConfig.lookahead_range must be 0 < low <= high, got {self.lookahead_range}"
            )


# Demonstrators for collection (``sncm-sim collect --expert``). "default" is the benchmarks' expert
# (its NoCrash score is the frozen ceiling). "cautious" (NoCrash recipe version 3) plans 2 m/s^2 for
# something on the route ahead instead of 4, so at 7.5 m/s it starts braking ~17 m behind a stopped
# car (the default: ~10 m, then near full brake within a second), and takes every junction at
# <= 4.5 m/s whether or not the world has granted it: braking that grows with what the camera shows
# (a car ahead getting bigger, a junction coming) rather than a late step on a cue it may not show.
EXPERT_PRESETS: dict[str, ExpertConfig] = {
    "default": ExpertConfig(),
    "cautious": ExpertConfig(obstacle_brake=2.0, junction_speed=4.5),
}


def expert_preset(name: str) -> ExpertConfig:
    try:
        return EXPERT_PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown expert preset {name!r}; presets: {', '.join(EXPERT_PRESETS)}") from None


def speed_profile(route: Route, cfg: ExpertConfig) -> np.ndarray:
    """(N,) the fastest speed [m/s] at each route point that still allows braking at
    ``comfort_brake`` for every later turn and to a stop at the goal."""
    limit = np.full(len(route.s), cfg.cruise_speed)
    pieces = route.graph.pieces
    for p in sorted(set(route.pieces)):  # curved roads (none in the grid towns)
        kappa = abs(pieces[p].curvature)
        if not pieces[p].is_connector and kappa > 1e-6:
            sel = route.piece == p
            limit[sel] = np.minimum(limit[sel], math.sqrt(cfg.lateral_accel / kappa))
    for j in route.junctions:
        kappa = max(abs(pieces[q].curvature) for q in (j.pieces or (j.piece,)))
        sel = (route.s >= j.s_begin) & (route.s <= j.s_end)
        if kappa > 1e-6:
            limit[sel] = min(cfg.cruise_speed, math.sqrt(cfg.lateral_accel / kappa))
        if cfg.junction_speed is not None:
            limit[sel] = np.minimum(limit[sel], cfg.junction_speed)
    limit[-1] = 0.0
    # v(s)^2 = min over later points j of (limit_j^2 + 2 b (s_j - s))
    reach = limit**2 + 2 * cfg.comfort_brake * route.s
    best = np.minimum.accumulate(reach[::-1])[::-1]
    return np.sqrt(np.maximum(best - 2 * cfg.comfort_brake * route.s, 0.0))


def pure_pursuit_angle(x: float, y: float, heading: float, target: np.ndarray, wheelbase: float) -> float:
    """Front-wheel angle [rad] (> 0 = left) that puts the rear axle on a circle through ``target``."""
    rx = x - wheelbase / 2 * math.cos(heading)
    ry = y - wheelbase / 2 * math.sin(heading)
    dx, dy = target[0] - rx, target[1] - ry
    alpha = math.atan2(dy, dx) - heading
    ld = max(math.hypot(dx, dy), 1e-3)
    return math.atan2(2 * wheelbase * math.sin(alpha), ld)


class Expert:
    """The privileged expert bound to a world; calling it returns the next ``Control``."""

    def __init__(self, world, config: ExpertConfig | None = None, route: Route | None = None) -> None:
        """``route``: drive this route instead of the world's (e.g. to take an exit other than the
        command's on purpose); junction turns are then not negotiated with traffic."""
        self.world = world
        self.cfg = config or ExpertConfig()
        self.own_route = route
        self._route: Route | None = None
        self._profile: np.ndarray | None = None
        self._index = 0

    def __call__(self, observation=None) -> Control:
        """The expert's control for the world's current state (``observation`` is not needed)."""
        w = self.world
        route = self.own_route or w.route
        if route is not self._route:
            self._route, self._profile, self._index = route, speed_profile(route, self.cfg), 0
        ego = w.ego
        if self.own_route is None:
            k = w.route_index
        else:
            k = self._index = max(self._index, route.project(ego.x, ego.y, self._index)[0])
        steer = self._steer(route, ego, route.s[k])
        v_des = self._target_speed(route, k)
        return self._longitudinal(v_des, ego.speed, steer)

    def gap_ahead(self) -> float:
        """Free distance [m] along the world's route to the first vehicle or pedestrian on it
        (``min_gap`` already taken off; inf when nothing is within ``scan_ahead``)."""
        w = self.world
        return self._obstacle_gap(w.route, w.route_index)

    def _steer(self, route: Route, ego, s_now: float) -> float:
        cfg, params = self.cfg, self.world.params
        lo, hi = cfg.lookahead_range
        ld = min(max(cfg.lookahead_base + cfg.lookahead_gain * ego.speed, lo), hi)
        target = route.point_at(s_now + ld)
        angle = pure_pursuit_angle(ego.x, ego.y, ego.heading, target, params.wheelbase)
        return angle_to_steer(angle, params)

    def _target_speed(self, route: Route, k: int) -> float:
        cfg = self.cfg
        ahead = min(k + 4, len(route.s) - 1)  # anticipate by ~2 m
        v = float(min(self._profile[k], self._profile[ahead]))
        if not cfg.reacts_to_traffic:
            return v
        gap = self._obstacle_gap(route, k)
        if gap < np.inf:
            v = min(v, math.sqrt(2 * cfg.obstacle_brake * max(gap, 0.0)))
        stop = self._junction_stop(route, k)
        if stop < np.inf:
            v = min(v, math.sqrt(2 * cfg.comfort_brake * max(stop, 0.0)))
        return v

    def _obstacle_gap(self, route: Route, k: int) -> float:
        """Free distance [m] along the route to the first vehicle or pedestrian on it."""
        w, cfg = self.world, self.cfg
        pts, half_len, half_w = w.obstacles()
        if len(pts) == 0:
            return np.inf
        ego = w.ego
        near = np.hypot(pts[:, 0] - ego.x, pts[:, 1] - ego.y) < cfg.scan_ahead + CAR_LENGTH
        if not near.any():
            return np.inf
        hi = route.index_at(route.s[k] + cfg.scan_ahead) + 1
        path = route.xy[k:hi:2]  # every ~1 m
        p = pts[near]
        d = np.hypot(p[:, None, 0] - path[None, :, 0], p[:, None, 1] - path[None, :, 1])  # (K, M)
        j = d.argmin(axis=1)
        on_path = d.min(axis=1) < CAR_WIDTH / 2 + half_w[near] + 0.5  # the distance at j
        if not on_path.any():
            return np.inf
        s_hit = route.s[k + 2 * j[on_path]] - route.s[k] - CAR_LENGTH / 2 - half_len[near][on_path]
        s_hit = s_hit[s_hit > -CAR_LENGTH / 2]
        return float(s_hit.min() - cfg.min_gap) if len(s_hit) else np.inf

    def _junction_stop(self, route: Route, k: int) -> float:
        """Distance [m] to the stop line of a junction the world has not yet granted, else inf."""
        w = self.world
        if self.own_route is not None or w.may_enter_next_junction():
            return np.inf
        j = w.next_route_junction()
        if j is None:
            return np.inf
        return max(j.s_begin - STOP_LINE_OFFSET - route.s[k], 0.0)

    def _longitudinal(self, v_des: float, v: float, steer: float) -> Control:
        p, cfg = self.world.params, self.cfg
        if v_des < 0.05 and v < 0.3:
            return Control(steer=steer, throttle=0.0, brake=0.5)  # hold
        a_des = clip(cfg.speed_gain * (v_des - v), -p.max_brake, p.max_accel)
        resist = p.rolling + p.drag * v * v
        engine = p.max_accel * max(1e-3, 1.0 - v / p.max_speed)
        if a_des + resist >= 0:
            return Control(steer=steer, throttle=clip((a_des + resist) / engine, 0.0, 1.0), brake=0.0)
        return Control(steer=steer, throttle=0.0, brake=clip(-(a_des + resist) / p.max_brake, 0.0, 1.0))


@dataclass(frozen=True)
class NoiseConfig:
    """CIL-style steering perturbations: triangular pulses the expert then recovers from.

    A pulse starts with ``rate`` [1/s] while none is running, lasts ``duration`` [s] and peaks at
    ``amplitude`` (steer units) to a random side. Set ``rate`` to 0 for clean driving."""

    rate: float = 0.1
    duration: tuple[float, float] = (0.5, 1.5)
    amplitude: tuple[float, float] = (0.1, 0.3)
    min_speed: float = 2.0  # [m/s] no noise while slower

    def __post_init__(self) -> None:
        if self.rate < 0:
            raise ValueError(f"NoiseConfig.rate must be >= 0, got {self.rate}")
        for name in ("duration", "amplitude"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"NoiseConfig.{name} must be 0 < low <= high, got {getattr(self, name)}")


class SteerNoise:
    """Adds the noise to an expert control; ``active`` says whether a pulse is running."""

    def __init__(self, rng: np.random.Generator, config: NoiseConfig | None = None, dt: float = 0.1) -> None:
        self.rng, self.cfg, self.dt = rng, config or NoiseConfig(), dt
        self._t = 0.0
        self._length = 0.0
        self._peak = 0.0
        self.active = False  # whether the last call perturbed the control

    def __call__(self, control: Control, speed: float) -> Control:
        """The control actually applied: ``control`` plus the running pulse, if any."""
        cfg = self.cfg
        running = self._t < self._length
        if not running and speed >= cfg.min_speed and self.rng.random() < cfg.rate * self.dt:
            self._t, self._length = 0.0, float(self.rng.uniform(*cfg.duration))
            self._peak = float(self.rng.uniform(*cfg.amplitude) * self.rng.choice([-1.0, 1.0]))
            running = True
        self.active = running
        if not running:
            return control
        phase = self._t / self._length
        value = self._peak * (1.0 - abs(2.0 * phase - 1.0))
        self._t += self.dt
        steer = clip(control.steer + value, -1.0, 1.0)
        return Control(steer=steer, throttle=control.throttle, brake=control.brake)
