"""What happens to the ego car: collisions (vehicle, pedestrian, other), lane infractions and the
exit it takes at each junction.

Collision intensities follow CARLA's measurements: accumulated impulse [kg m/s], here the ego's
mass times the closing speed at first contact.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from sncm.commands import Command
from sncm.simulator.decor import POLE_RADIUS, TREE_TRUNK_RADIUS, Decor
from sncm.simulator.kinematics import CAR_LENGTH, CAR_WIDTH, VehicleState
from sncm.simulator.lanes import Turn, turn_between
from sncm.simulator.layout import Layout
from sncm.simulator.pedestrians import PEDESTRIAN_RADIUS
from sncm.simulator.roadmap import SIDEWALK, RoadMap

EGO_MASS = 1500.0  # [kg]
VEHICLE, PEDESTRIAN, OTHER = "vehicle", "pedestrian", "other"
COLLISION_KINDS = (VEHICLE, PEDESTRIAN, OTHER)
INFRACTION_THRESHOLD = 0.3  # a lane infraction starts when this fraction of the car is in the wrong place


def _box_corners(x: float, y: float, h: float, length: float, width: float) -> np.ndarray:
    c, s = math.cos(h), math.sin(h)
    hl, hw = length / 2, width / 2
    local = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
    return np.array([x, y]) + local @ np.array([[c, s], [-s, c]])


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quadrilaterals given as (4, 2) corner arrays."""
    for poly in (a, b):
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


@dataclass(frozen=True)
class Contact:
    kind: str
    other: int  # index of the vehicle, pedestrian or object
    closing_speed: float  # [m/s]


CELL = 8.0  # [m] side of the hash cells that index the static objects


class CollisionChecker:
    """Tests the ego's box against traffic, pedestrians and the town's static objects.

    Static objects are indexed by cell, each registered in every cell within reach of the car's
    half diagonal, so one dictionary lookup finds the few an ego centre could touch."""

    def __init__(self, decor: Decor) -> None:
        self.circles = np.concatenate([decor.trees, decor.poles]).reshape(-1, 2)
        self.radii = np.concatenate(
            [np.full(len(decor.trees), TREE_TRUNK_RADIUS), np.full(len(decor.poles), POLE_RADIUS)]
        )
        self.buildings = decor.buildings
        reach = math.hypot(CAR_LENGTH, CAR_WIDTH) / 2 + 0.5
        self.cells: dict[tuple[int, int], tuple[list[int], list[int]]] = {}
        self._circle_cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        for i, (x, y) in enumerate(self.circles):
            self._register((x - reach, y - reach, x + reach, y + reach), i, 0)
        for j, (x0, y0, x1, y1) in enumerate(self.buildings):
            self._register((x0 - reach, y0 - reach, x1 + reach, y1 + reach), j, 1)

    def _cell_circles(self, cell: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Indices, centres (C, 2) [m] and radii [m] of a cell's circles (cached per cell)."""
        found = self._circle_cache.get(cell)
        if found is None:
            idx = np.array(self.cells[cell][0])
            found = self._circle_cache[cell] = (idx, self.circles[idx], self.radii[idx])
        return found

    def _register(self, box: tuple[float, float, float, float], index: int, kind: int) -> None:
        for cx in range(math.floor(box[0] / CELL), math.floor(box[2] / CELL) + 1):
            for cy in range(math.floor(box[1] / CELL), math.floor(box[3] / CELL) + 1):
                self.cells.setdefault((cx, cy), ([], []))[kind].append(index)

    def contacts(
        self,
        ego: VehicleState,
        traffic_xyh: tuple[np.ndarray, np.ndarray, np.ndarray],
        traffic_v: np.ndarray,
        peds: np.ndarray,
    ) -> list[Contact]:
        out: list[Contact] = []
        tx, ty, th = traffic_xyh
        if len(tx):
            near = (np.hypot(tx - ego.x, ty - ego.y) < CAR_LENGTH + 0.5).nonzero()[0]
            if len(near):
                box = _box_corners(ego.x, ego.y, ego.heading, CAR_LENGTH, CAR_WIDTH)
            for i in near:
                if boxes_overlap(box, _box_corners(tx[i], ty[i], th[i], CAR_LENGTH, CAR_WIDTH)):
                    rel = ego.speed * np.array([math.cos(ego.heading), math.sin(ego.heading)])
                    rel -= traffic_v[i] * np.array([math.cos(th[i]), math.sin(th[i])])
                    out.append(Contact(VEHICLE, int(i), float(np.linalg.norm(rel))))
        cell = (math.floor(ego.x / CELL), math.floor(ego.y / CELL))
        circles, buildings = self.cells.get(cell, ((), ()))
        n_peds = len(peds)
        if circles:  # pedestrians and the cell's trees and poles in one test
            idx, pts, radii = self._cell_circles(cell)
            if n_peds:
                pts = np.concatenate([peds, pts])
                radii = np.concatenate([np.full(n_peds, PEDESTRIAN_RADIUS), radii])
            hits = self._in_box(ego, pts, radii)
        else:
            hits = self._in_box(ego, peds, PEDESTRIAN_RADIUS) if n_peds else ()
        for i in hits:
            if i < n_peds:
                out.append(Contact(PEDESTRIAN, int(i), ego.speed))
            else:
                out.append(Contact(OTHER, int(idx[i - n_peds]), ego.speed))
        if buildings:
            box = _box_corners(ego.x, ego.y, ego.heading, CAR_LENGTH, CAR_WIDTH)
            for j in buildings:
                x0, y0, x1, y1 = self.buildings[j]
                if boxes_overlap(box, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])):
                    out.append(Contact(OTHER, len(self.circles) + int(j), ego.speed))
        return out

    @staticmethod
    def _in_box(ego: VehicleState, pts: np.ndarray, radius) -> np.ndarray:
        c, s = math.cos(ego.heading), math.sin(ego.heading)
        dx, dy = pts[:, 0] - ego.x, pts[:, 1] - ego.y
        lx, ly = dx * c + dy * s, -dx * s + dy * c
        ex = np.maximum(np.abs(lx) - CAR_LENGTH / 2, 0.0)  # distance outside the box per axis
        ey = np.maximum(np.abs(ly) - CAR_WIDTH / 2, 0.0)
        return (ex * ex + ey * ey < np.asarray(radius) ** 2).nonzero()[0]  # 1-D: cheaper than flatnonzero


class CollisionLog:
    """Counts and accumulated intensities [kg m/s] of collisions, per kind."""

    def __init__(self) -> None:
        self.count = dict.fromkeys(COLLISION_KINDS, 0)
        self.intensity = dict.fromkeys(COLLISION_KINDS, 0.0)

    def record(self, contacts: list[Contact]) -> None:
        """Count each contact as one collision (the caller decides which contacts are new)."""
        for c in contacts:
            self.count[c.kind] += 1
            self.intensity[c.kind] += EGO_MASS * c.closing_speed


@dataclass(frozen=True)
class JunctionEvent:
    """The ego passed a junction area: the command it was given on entering and the exit it took."""

    node: int
    node_name: str
    kind: str  # "X", "T" or "corner"
    command: Command
    exit: Turn
    t_enter: float  # [s]
    t_exit: float  # [s]
    entry_road: int = -1  # the road (layout index) of the arm it came in by
    exit_road: int = -1  # ... and left by (-1: off the road, or no exit yet)
    angle: float | None = None  # [deg] heading change from the entry arm to the exit arm, > 0 = left

    @property
    def mismatch(self) -> bool | None:
        """True if the command named an exit (left/right/straight) and the car took another one (an
        off-road exit and no exit included); None when the command named none (follow_lane)."""
        if self.command is Command.FOLLOW_LANE:
            return None
        return self.exit.command is not self.command

    def as_dict(self) -> dict:
        d = asdict(self)
        d.update(command=self.command.label, exit=self.exit.value, mismatch=self.mismatch)
        return d


class JunctionTracker:
    """Watches the ego enter and leave junction areas and records a ``JunctionEvent`` for each."""

    def __init__(self, layout: Layout, roadmap: RoadMap) -> None:
        self.layout, self.roadmap = layout, roadmap
        self.events: list[JunctionEvent] = []
        self._inside: tuple[int, np.ndarray, Command, float] | None = None

    def update(self, t: float, x: float, y: float, command: Command) -> JunctionEvent | None:
        node = self.roadmap.junction_at(x, y)
        if self._inside is None:
            if node >= 0:
                self._inside = (node, np.array([x, y]), command, t)
            return None
        n, entry, cmd, t0 = self._inside
        if node == n:
            return None
        self._inside = None
        event = self._event(n, entry, np.array([x, y]), cmd, t0, t)
        self.events.append(event)
        if node >= 0:
            self._inside = (node, np.array([x, y]), command, t)
        return event

    def pending(self, t: float) -> JunctionEvent | None:
        """The passage under way, as a ``NO_EXIT`` event (an episode that ends inside a junction area)."""
        if self._inside is None:
            return None
        n, entry, cmd, t0 = self._inside
        c, arms = self.layout.nodes[n], self.layout.arms(n)
        r_in = max(arms, key=lambda ra: float((entry - c) @ ra[1]))[0]
        return JunctionEvent(n, self.layout.node_names[n], self._kind(n), cmd, Turn.NO_EXIT, t0, t, r_in)

    def _kind(self, n: int) -> str:
        return self.layout.node_kind(n)

    def _event(
        self, n: int, entry: np.ndarray, exit_: np.ndarray, cmd: Command, t0: float, t1: float
    ) -> JunctionEvent:
        """The exit is the arm the car left by, decided by the surface it left onto: a lane or
        junction tarmac counts as that arm; sidewalk or grass is ``OFF_ROAD`` (no arm)."""
        c = self.layout.nodes[n]
        arms = self.layout.arms(n)
        r_in, a_in = max(arms, key=lambda ra: float((entry - c) @ ra[1]))
        r_out, a_out = max(arms, key=lambda ra: float((exit_ - c) @ ra[1]))
        on_road = int(self.roadmap.label_at(np.array([exit_[0]]), np.array([exit_[1]]))[0]) > SIDEWALK
        if not on_road:
            turn = Turn.OFF_ROAD
        elif getattr(self.layout, "paths", None):  # a network town: CARLA's angle rule
            turn = exit_turn(self.layout, n, a_in, a_out)
        else:
            turn = turn_between(-a_in, a_out)
        angle = _arm_angle(a_in, a_out) if on_road else None
        return JunctionEvent(
            n,
            self.layout.node_names[n],
            self._kind(n),
            cmd,
            turn,
            t0,
            t1,
            r_in,
            r_out if on_road else -1,
            angle,
        )


def _arm_angle(a_in: np.ndarray, a_out: np.ndarray) -> float:
    """Heading change [deg] from entering along arm ``a_in`` to leaving along ``a_out`` (unit
    directions from the node); 180 back out by the same arm."""
    if float(a_in @ a_out) > 0.999:
        return 180.0
    return math.degrees(math.atan2(-a_in[0] * a_out[1] + a_in[1] * a_out[0], float(-a_in @ a_out)))


def exit_turn(layout, node: int, a_in: np.ndarray, a_out: np.ndarray) -> Turn:
    """The exit of a network junction from arm ``a_in`` to arm ``a_out`` (unit directions from the
    node), by the angle rule the commands use; back out by the arm it came in by is a U-turn, except
    at a roundabout, where going round (180 degrees) is the left its command says."""
    from sncm.simulator.network import turn_of_angle

    if float(a_in @ a_out) > 0.999 and node not in layout.roundabouts:
        return Turn.U_TURN
    return Turn(turn_of_angle(_arm_angle(a_in, a_out)))


class Infractions:
    """Per-step lane fractions and counts of infractions (each time a fraction rises past the threshold)."""

    def __init__(self) -> None:
        self.opposite_lane = 0
        self.off_road = 0
        self._was = (False, False)
        self.opposite_distance = 0.0  # [m] driven with any part in the opposite lane
        self.off_road_distance = 0.0  # [m]

    def update(self, opposite: float, off_road: float, distance: float) -> None:
        now = (opposite > INFRACTION_THRESHOLD, off_road > INFRACTION_THRESHOLD)
        self.opposite_lane += int(now[0] and not self._was[0])
        self.off_road += int(now[1] and not self._was[1])
        self.opposite_distance += distance if opposite > 0 else 0.0
        self.off_road_distance += distance if off_road > 0 else 0.0
        self._was = now
