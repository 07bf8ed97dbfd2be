"""The simulation core: one ego car on a route through a town, with traffic and pedestrians.

``World`` knows nothing about drawing; ``sncm.simulator.Simulator`` adds the camera. One ``step``
is ``dt`` = 0.1 s: the ego moves under its controls, traffic and pedestrians move, contacts are
checked (a collision stops the ego where it was), then progress along the route, the command,
junction passages and lane infractions are updated. All randomness comes from the seed given to
``reset``, split into independent streams, so the same seed gives the same episode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from sncm.commands import Command
from sncm.corl import GOAL_RADIUS_M, goal_reached
from sncm.errors import InvalidInputError
from sncm.simulator.events import (
    COLLISION_KINDS,
    CollisionChecker,
    CollisionLog,
    Infractions,
    JunctionTracker,
)
from sncm.simulator.kinematics import (
    CAR_LENGTH,
    CAR_WIDTH,
    DT,
    Control,
    VehicleParams,
    VehicleState,
    footprint,
    footprint_offsets,
    step_vehicle,
    vehicle_params,
)
from sncm.simulator.lanes import LanePose
from sncm.simulator.pedestrians import PEDESTRIAN_RADIUS, PedestrianConfig, Pedestrians
from sncm.simulator.planner import COMMAND_DISTANCE, Route, RouteJunction, plan_route
from sncm.simulator.town import Town, load_town
from sncm.simulator.traffic import EGO, EgoClaim, Traffic, TrafficConfig

GOAL_RADIUS = GOAL_RADIUS_M  # [m] CoRL2017: an episode succeeds within 2 m of the goal (sncm.corl)
STREAMS = (
    "episode",
    "traffic",
    "pedestrians",
    "noise",
    "render",
    "timing",
)  # appended streams leave the others as they were
PEDESTRIAN_LOOKAHEAD = 1.5  # [s] how far ahead drivers extrapolate a walking pedestrian
RING_RECHECK_UNTIL = 3.0  # [m] before a roundabout's entry arc, the ego's grant is final


@dataclass(frozen=True)
class StepInfo:
    """What the simulator reports after each step (typed, so a renamed field fails where it is read,
    never silently). Lengths [m], times [s], speeds [m/s], angles [rad]; ``collisions`` counts and
    ``collision_intensity`` [N s] per kind (``COLLISION_KINDS``); ``opposite_lane`` / ``off_road`` the
    share of the car's footprint there this step; ``infractions`` counts entries into each;
    ``junction_event`` the passage that closed this step (or None); ``junctions`` every passage so far;
    ``weather`` the preset id (set by ``Simulator``; None from a bare ``World``)."""

    time: float
    step: int
    position: tuple[float, float]
    heading: float
    speed: float
    command: Command
    distance_to_goal: float
    route_length: float
    route_remaining: float
    goal_reached: bool
    distance_travelled: float
    collided: bool
    collisions: dict[str, int]
    collision_intensity: dict[str, float]
    opposite_lane: float
    off_road: float
    infractions: dict[str, int]
    junction_event: object | None
    junctions: tuple
    replans: int
    traffic: dict[str, int]
    weather: int | None = None

    def to_dict(self) -> dict:
        """A plain dict of the fields (Gymnasium's ``info``)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def __getitem__(self, name: str):
        """``info["time"]``: the fields read as a dict's items too."""
        if name not in self.__dataclass_fields__:
            raise KeyError(name)
        return getattr(self, name)


@dataclass(frozen=True)
class WorldConfig:
    """Settings of the simulation core. Distances [m], times [s]."""

    dt: float = DT
    command_distance: float = COMMAND_DISTANCE
    goal_radius: float = GOAL_RADIUS
    claim_distance: float = 25.0  # the ego asks for a junction this far before its connector
    off_route_distance: float = 3.0  # further than this from the route: plan again from here
    min_route_length: float = 60.0  # for a goal drawn at random
    contact_memory: float = 1.0  # a contact with the same thing within this time is the same collision
    vehicle: VehicleParams | str = field(default_factory=VehicleParams)  # or a name in VEHICLES
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    pedestrians: PedestrianConfig = field(default_factory=PedestrianConfig)
    # each step lasts dt * (1 + u), u uniform in [-dt_jitter, dt_jitter] from the seed's "timing"
    # stream: frames whose intervals vary, as a client's real clock would give them (0: fixed dt)
    dt_jitter: float = 0.0

    def __post_init__(self) -> None:
        for name in ("dt", "command_distance", "goal_radius", "claim_distance", "off_route_distance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"WorldConfig.{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.dt_jitter < 1.0:
            raise ValueError(f"WorldConfig.dt_jitter must be in [0, 1), got {self.dt_jitter}")
        object.__setattr__(self, "vehicle", vehicle_params(self.vehicle))


PoseLike = LanePose | int | tuple[float, float, float] | None


class World:
    """The ego car, its route, traffic, pedestrians and the event logs of one episode."""

    def __init__(self, town: str | Town = "town01", config: WorldConfig | None = None) -> None:
        self.town = load_town(town)
        self.cfg = config or WorldConfig()
        self.params = self.cfg.vehicle
        self.checker = CollisionChecker(self.town.decor)
        self._spawns = self.town.spawn_points()
        self._footprint = footprint_offsets(CAR_LENGTH, CAR_WIDTH, nx=4, ny=3)
        self.route: Route | None = None
        self._sizes: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

    # -- episode set-up ---------------------------------------------------------------------------
    def reset(
        self,
        seed: int = 0,
        start: PoseLike = None,
        goal: PoseLike = None,
        n_vehicles: int = 0,
        n_pedestrians: int = 0,
    ) -> dict:
        """Start an episode; returns the first info dict (see ``info``).

        ``start`` / ``goal``: a ``LanePose``, an index into ``town.spawn_points()``, an (x, y,
        heading) tuple near a lane centre line, or None to draw one from ``seed``."""
        for name, n in (("n_vehicles", n_vehicles), ("n_pedestrians", n_pedestrians)):
            if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
                raise InvalidInputError(f"must be a whole number >= 0, got {n!r}", where=name)
        seq = np.random.SeedSequence(int(seed))
        self.rngs = dict(
            zip(STREAMS, (np.random.default_rng(s) for s in seq.spawn(len(STREAMS))), strict=True)
        )
        self.seed = int(seed)
        rng = self.rngs["episode"]
        start_pose = (
            self._pose(start, "start")
            if start is not None
            else self._spawns[int(rng.integers(len(self._spawns)))]
        )
        goal_pose = self._pose(goal, "goal") if goal is not None else self._random_goal(start_pose, rng)
        self.route = plan_route(self.town.lanes, start_pose, goal_pose, self.cfg.command_distance)
        self.route_length = self.route.length
        self.start, self.goal = start_pose, goal_pose
        self.ego = VehicleState(start_pose.x, start_pose.y, start_pose.heading, 0.0)
        self.traffic = Traffic(
            self.town.lanes, self.rngs["traffic"], int(n_vehicles), start_pose, self.cfg.traffic
        )
        self.pedestrians = Pedestrians(
            self.town.walk, self.rngs["pedestrians"], int(n_pedestrians), self.cfg.pedestrians
        )
        self.collisions = CollisionLog()
        self._last_contact: dict[tuple[str, int], float] = {}
        self.junctions = JunctionTracker(self.town.layout, self.town.roadmap)
        self.infractions = Infractions()
        self.route_index, self.time, self.steps, self.replans, self.distance = 0, 0.0, 0, 0, 0.0
        self.last_dt = self.cfg.dt  # [s] the last step's length (varies with dt_jitter)
        self.claim: EgoClaim | None = None
        self._velocity = np.zeros(2)
        self.acceleration = np.zeros(2)
        self.last_control = Control()
        self._update_claim()
        self.command = self.route.command_at(0)
        self.junctions.update(self.time, self.ego.x, self.ego.y, self.command)
        self._fractions = self._surface()
        self._collided = False
        self._event = None
        return self.info()

    def _pose(self, value: PoseLike, what: str) -> LanePose:
        if isinstance(value, LanePose):
            return value
        if isinstance(value, int | np.integer) and not isinstance(value, bool):
            if not 0 <= value < len(self._spawns):
                raise InvalidInputError(
                    f"spawn point {value} does not exist (0..{len(self._spawns) - 1})", where=what
                )
            return self._spawns[int(value)]
        try:
            x, y, h = (float(v) for v in value)  # type: ignore[union-attr]
        except (TypeError, ValueError):
            raise InvalidInputError(
                f"expected a LanePose, a spawn index or (x, y, heading), got {value!r}", where=what
            ) from None
        found = self.town.lanes.locate(x, y, h)
        if found is None:
            raise InvalidInputError(
                f"({x:.1f}, {y:.1f}) heading {h:.2f} rad is not on a lane centre line", where=what
            )
        return self.town.lanes.lane_pose(*found)

    def _random_goal(self, start: LanePose, rng: np.random.Generator) -> LanePose:
        for _ in range(200):
            goal = self._spawns[int(rng.integers(len(self._spawns)))]
            if (
                goal.piece != start.piece
                and plan_route(self.town.lanes, start, goal).length >= self.cfg.min_route_length
            ):
                return goal
        raise InvalidInputError(f"no goal at least {self.cfg.min_route_length} m away found", where="goal")

    # -- stepping ---------------------------------------------------------------------------------
    def step(self, control: object) -> dict:
        """Apply one control (a ``Control``, a dict or [steer, throttle, brake]) for ``dt``; returns info."""
        if self.route is None:
            raise InvalidInputError("call reset() before step()", where="world")
        control = Control.of(control)
        dt = self.cfg.dt
        if self.cfg.dt_jitter > 0:
            dt *= 1.0 + float(self.rngs["timing"].uniform(-self.cfg.dt_jitter, self.cfg.dt_jitter))
        self.last_dt = dt
        prev = self.ego
        self.ego = step_vehicle(prev, control, self.params, dt)
        self.last_control = control
        if self.traffic.n or self.pedestrians.n:
            self._move_others(dt)
        self.time += dt
        self.steps += 1
        self._collided = self._resolve_contacts(prev)
        moved = math.hypot(self.ego.x - prev.x, self.ego.y - prev.y)
        self.distance += moved
        velocity = self.ego.speed * np.array([math.cos(self.ego.heading), math.sin(self.ego.heading)])
        self.acceleration = (velocity - self._velocity) / dt
        self._velocity = velocity
        self._follow_route()
        self._update_claim()
        self._event = self.junctions.update(self.time, self.ego.x, self.ego.y, self.command)
        self._fractions = self._surface()
        self.infractions.update(*self._fractions, moved)
        return self.info()

    def _move_others(self, dt: float) -> None:
        ego, t, p = self.ego, self.traffic, self.pedestrians
        road = p.on_road().nonzero()[0]  # only these can be in a car's way
        others = np.empty((1 + len(road), 2))
        others[0] = ego.x, ego.y
        others[1:] = p.xy[road]
        half_len, half_w = self._half_sizes(1, len(road))  # the ego as a car, then the pedestrians
        t.step(dt, others, half_len.copy(), half_w.copy(), self.claim)
        n = t.n
        vehicles = np.empty((1 + n, 2))
        vehicles[0] = ego.x, ego.y
        vehicles[1:, 0], vehicles[1:, 1] = t.x, t.y
        speeds, headings = np.empty(1 + n), np.empty(1 + n)
        speeds[0], speeds[1:] = ego.speed, t.v
        headings[0], headings[1:] = ego.heading, t.h
        p.step(dt, vehicles, speeds, headings)

    def _resolve_contacts(self, prev: VehicleState) -> bool:
        contacts = self.checker.contacts(
            self.ego, (self.traffic.x, self.traffic.y, self.traffic.h), self.traffic.v, self.pedestrians.xy
        )
        if not contacts:
            return False
        fresh = [
            c
            for c in contacts
            if self.time - self._last_contact.get((c.kind, c.other), -np.inf) > self.cfg.contact_memory
        ]
        for c in contacts:
            self._last_contact[(c.kind, c.other)] = self.time
        self.collisions.record(fresh)
        for c in contacts:
            if c.kind == "pedestrian":
                self.pedestrians.down[c.other] = True
        self.ego = VehicleState(prev.x, prev.y, prev.heading, 0.0, prev.steer_angle)  # stopped by the impact
        return bool(fresh)

    def _follow_route(self) -> None:
        k, d = self.route.project(self.ego.x, self.ego.y, self.route_index)
        self.route_index = max(k, self.route_index) if d < self.cfg.off_route_distance else k
        if d > self.cfg.off_route_distance and self.town.roadmap.junction_at(self.ego.x, self.ego.y) < 0:
            self._replan()
        self.command = self.route.command_at(self.route_index)

    def _replan(self) -> None:
        found = self.town.lanes.locate(self.ego.x, self.ego.y, self.ego.heading)
        if found is None:
            return  # off the lanes (sidewalk, grass): keep the old route until back on one
        here = self.town.lanes.lane_pose(*found)
        self.route = plan_route(self.town.lanes, here, self.goal, self.cfg.command_distance)
        self.route_index = 0
        self.replans += 1

    # -- junction access --------------------------------------------------------------------------
    def next_route_junction(self) -> RouteJunction | None:
        """The next T/X junction connector on the route that the ego has not yet left."""
        s = self.route.s[self.route_index]
        for j in self.route.junctions:
            if j.at_junction and j.s_end > s:
                return j
        return None

    def _update_claim(self) -> None:
        node = self.town.roadmap.junction_at(self.ego.x, self.ego.y)
        j = self.next_route_junction()
        s = self.route.s[self.route_index]
        if node >= 0 and self.town.roadmap.node_degree[node] >= 3:
            mine = j is not None and j.node == node
            piece = j.piece if mine else None
            pieces = j.pieces if mine and len(j.pieces) > 1 else ()
            here = int(self.route.piece[self.route_index])
            if here in pieces:  # what is left of the passage: traffic may go in behind it
                pieces = pieces[pieces.index(here) :]
            self.claim = EgoClaim(
                node, piece, granted=True, pieces=pieces
            )  # it is there, whatever traffic wants
        elif j is not None and j.s_begin - s <= self.cfg.claim_distance and not self._queued(j, s):
            if self.claim is None or (self.claim.node, self.claim.piece) != (j.node, j.piece):
                self.claim = EgoClaim(j.node, j.piece, pieces=j.pieces if len(j.pieces) > 1 else ())
            # a roundabout's grant is looked at again until just before the entry: ring traffic
            # never asks, so a car that came round since the grant takes it back
            recheck = len(j.pieces) > 1 and j.s_begin - s > RING_RECHECK_UNTIL
            if not self.claim.granted or recheck:
                self.claim.granted = self.traffic.can_enter(j.node, j.piece, EGO, None)
        else:
            self.claim = None

    def _queued(self, j: RouteJunction, s: float) -> bool:
        """Whether a traffic car waits between the ego and junction ``j`` (it goes first)."""
        t = self.traffic
        if t.n == 0:
            return False
        k = self.route.pieces.index(j.piece)
        if k == 0:
            return False
        lane = self.route.pieces[k - 1]
        to_end = self.town.lanes.length[lane] - t.s
        return bool(np.any((t.piece == lane) & (to_end < j.s_begin - s)))

    def may_enter_next_junction(self) -> bool:
        """False while the ego is near the next junction on its route and traffic holds it."""
        j = self.next_route_junction()
        if j is None or self.claim is None or self.claim.node != j.node:
            return True
        return self.claim.granted

    # -- what others see ---------------------------------------------------------------------------
    def obstacles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Traffic and pedestrians: positions (K, 2) [m] and half length / half width (K,) [m].
        Each walking pedestrian also appears where it will be in ``PEDESTRIAN_LOOKAHEAD`` seconds,
        so a driver brakes for someone about to step into its path."""
        t, p = self.traffic, self.pedestrians
        if t.n == 0 and p.n == 0:
            return np.zeros((0, 2)), np.zeros(0), np.zeros(0)
        # a pedestrian on a sidewalk is never in the way, nor where it will be unless it is crossing
        road = p.on_road().nonzero()[0]
        n, r = t.n, len(road)
        pts = np.empty((n + 2 * r, 2))
        pts[:n, 0], pts[:n, 1] = t.x, t.y
        xy = pts[n : n + r]
        xy[:] = p.xy[road]
        np.add(xy, PEDESTRIAN_LOOKAHEAD * p.velocity()[road], out=pts[n + r :])  # where it will be
        half_len, half_w = self._half_sizes(n, 2 * r)
        return pts, half_len.copy(), half_w.copy()

    def _half_sizes(self, n_cars: int, n_peds: int) -> tuple[np.ndarray, np.ndarray]:
        """Half lengths and widths [m] of ``n_cars`` cars followed by ``n_peds`` pedestrians (cached)."""
        key = (n_cars, n_peds)
        found = self._sizes.get(key)
        if found is None:
            half_len = np.full(n_cars + n_peds, PEDESTRIAN_RADIUS)
            half_w = half_len.copy()
            half_len[:n_cars], half_w[:n_cars] = CAR_LENGTH / 2, CAR_WIDTH / 2
            found = self._sizes[key] = (half_len, half_w)
        return found

    def _surface(self) -> tuple[float, float]:
        pts = footprint(self.ego.x, self.ego.y, self.ego.heading, self._footprint)
        return self.town.roadmap.surface_fractions(pts[:, 0], pts[:, 1], self.ego.heading)

    @property
    def distance_to_goal(self) -> float:
        """Straight-line distance [m] from the car's centre to the goal."""
        return math.hypot(self.ego.x - self.goal.x, self.ego.y - self.goal.y)

    def info(self) -> StepInfo:
        """The step's measurements and events (``StepInfo``)."""
        e = self.junctions.events
        return StepInfo(
            time=self.time,
            step=self.steps,
            position=(self.ego.x, self.ego.y),
            heading=self.ego.heading,
            speed=self.ego.speed,
            command=self.command,
            distance_to_goal=self.distance_to_goal,
            route_length=self.route_length,
            route_remaining=self.route.length - float(self.route.s[self.route_index]),
            goal_reached=goal_reached(self.distance_to_goal, self.cfg.goal_radius),
            distance_travelled=self.distance,
            collided=self._collided,
            collisions=dict(self.collisions.count),
            collision_intensity=dict(self.collisions.intensity),
            opposite_lane=self._fractions[0],
            off_road=self._fractions[1],
            infractions={
                "opposite_lane": self.infractions.opposite_lane,
                "off_road": self.infractions.off_road,
            },
            junction_event=self._event,
            junctions=tuple(e),
            replans=self.replans,
            traffic={"vehicles": self.traffic.n, "pedestrians": self.pedestrians.n},
        )


__all__ = ["COLLISION_KINDS", "GOAL_RADIUS", "StepInfo", "World", "WorldConfig", "Command"]
