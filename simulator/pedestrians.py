"""Pedestrians: they walk the sidewalks' centre lines and cross at the zebra crossings of T and X
junctions once no vehicle is close (numpy, vectorised).

The walking network is built from the layout: along both sides of every road, round every corner
of a junction, straight on past the missing arm of a T, round the outside of a bend, and across
each arm of a junction at its crosswalk. A pedestrian walks one edge at a time and picks a random
next edge at each end (not straight back while there is a choice).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sncm.simulator.lanes import right_of
from sncm.simulator.layout import Layout

CROSSWALK_START = 0.5  # [m] past the junction area's edge, along the arm
CROSSWALK_WIDTH = 3.0  # [m] of zebra stripes along the road
PEDESTRIAN_RADIUS = 0.3  # [m] of the body, for collisions
PEDESTRIAN_HEIGHT = 1.75  # [m]


def crosswalk_distance(layout: Layout) -> float:
    """Distance [m] from a node centre to the middle of its crosswalks."""
    return layout.junction_reach + CROSSWALK_START + CROSSWALK_WIDTH / 2


@dataclass(frozen=True)
class PedestrianConfig:
    """Walking speeds [m/s] and how much room a pedestrian wants before crossing [m]."""

    speed: tuple[float, float] = (1.0, 1.6)
    gap_time: float = 5.0  # [s] no vehicle may be due at the crosswalk sooner than this
    clearance: float = 7.0  # [m] nor this close to its centre, moving or not

    def __post_init__(self) -> None:
        lo, hi = self.speed
        if not 0 < lo <= hi:
            raise ValueError(f"PedestrianConfig.speed must be 0 < low <= high, got {self.speed}")
        if self.clearance <= 0 or self.gap_time <= 0:
            raise ValueError("PedestrianConfig.clearance and .gap_time must be > 0")


class WalkGraph:
    """Directed walking edges: ``a`` -> ``b`` (E, 2) [m], and which edges cross a road."""

    def __init__(self, layout: Layout) -> None:
        self._key: dict[tuple[float, float], int] = {}
        self.points: list[tuple[float, float]] = []
        edges: set[tuple[int, int, bool]] = set()
        for u, v, crossing in self._segments(layout):
            i, j = self._node(u), self._node(v)
            if i != j:
                edges.add((min(i, j), max(i, j), crossing))
        pairs = sorted(edges)
        src = [i for i, j, _ in pairs] + [j for i, j, _ in pairs]
        dst = [j for i, j, _ in pairs] + [i for i, j, _ in pairs]
        pts = np.array(self.points)
        self.a, self.b = pts[src], pts[dst]
        self.src, self.dst = np.array(src), np.array(dst)
        self.crossing = np.array([c for *_, c in pairs] * 2, dtype=bool)
        self.length = np.linalg.norm(self.b - self.a, axis=1)
        self.delta = self.b - self.a  # (E, 2) [m]
        self.unit = self.delta / self.length[:, None]  # (E, 2) walking direction
        self.centre = (self.a + self.b) / 2  # (E, 2) [m]
        self.reverse = np.concatenate([np.arange(len(pairs)) + len(pairs), np.arange(len(pairs))])
        self.out: list[np.ndarray] = [np.flatnonzero(self.src == k) for k in range(len(self.points))]

    def _node(self, p: np.ndarray) -> int:
        key = (round(float(p[0]), 3), round(float(p[1]), 3))
        if key not in self._key:
            self._key[key] = len(self.points)
            self.points.append(key)
        return self._key[key]

    @staticmethod
    def _segments(layout: Layout):
        off = layout.half_road + layout.sidewalk_width / 2  # sidewalk centre line from the road's
        along = crosswalk_distance(layout)
        rc, sw = layout.curb_radius, layout.sidewalk_width
        for n in range(len(layout.nodes)):
            c = layout.nodes[n]
            arms = [np.round(d) for _, d in layout.arms(n)]
            has = {tuple(a) for a in arms}
            for a in arms:
                if len(arms) >= 3:  # the crosswalk over this arm
                    yield c + along * a + off * right_of(a), c + along * a - off * right_of(a), True
                for q in (right_of(a), -right_of(a)):  # the side this sidewalk end faces
                    end = c + along * a + off * q
                    if tuple(q) in has:  # round the kerb of the corner shared with arm q
                        mid = c + (layout.half_road + rc) * (a + q) - (rc - sw / 2) * (a + q) / np.sqrt(2)
                        yield end, mid, False
                        yield mid, c + along * q + off * a, False
                    elif tuple(-a) in has:  # straight on past a T's missing arm
                        yield end, c - along * a + off * q, False
                    else:  # round the outside of a bend
                        yield end, c - off * a + off * q, False
        for a_i, b_i in layout.roads:
            pa, pb = layout.nodes[a_i], layout.nodes[b_i]
            d = (pb - pa) / np.linalg.norm(pb - pa)
            for s in (1, -1):
                yield pa + along * d + s * off * right_of(d), pb - along * d + s * off * right_of(d), False


class Pedestrians:
    """``n`` pedestrians on the walk graph; ``step`` moves them by ``dt`` seconds."""

    def __init__(
        self, walk: WalkGraph, rng: np.random.Generator, n: int, config: PedestrianConfig | None = None
    ):
        self.walk, self.rng, self.cfg = walk, rng, config or PedestrianConfig()
        paths = np.flatnonzero(~walk.crossing)
        w = walk.length[paths] / walk.length[paths].sum()
        self.edge = rng.choice(paths, size=n, p=w) if n else np.zeros(0, dtype=np.int64)
        self.s = rng.uniform(0.0, 1.0, n) * walk.length[self.edge]
        lo, hi = self.cfg.speed
        self.speed = rng.uniform(lo, hi, n)
        self.down = np.zeros(n, dtype=bool)  # hit by a car: stays where it fell
        self.waiting = np.zeros(n, dtype=bool)
        self.shirt = rng.integers(0, 1 << 16, n)  # the renderer picks clothes from this
        self.xy = self._positions()

    @property
    def n(self) -> int:
        return len(self.edge)

    def _positions(self, length: np.ndarray | None = None) -> np.ndarray:
        """(n, 2) [m]; ``length``: the current edges' lengths, if already gathered."""
        e = self.edge
        t = (self.s / (self.walk.length[e] if length is None else length))[:, None]
        return self.walk.a[e] + t * self.walk.delta[e]

    def _roads_clear(
        self, edges: np.ndarray, vehicles: np.ndarray, speeds: np.ndarray, headings: np.ndarray
    ) -> np.ndarray:
        """Per crossing edge: no vehicle near its crosswalk, and none heading for it due within ``gap_time``."""
        if len(vehicles) == 0:
            return np.ones(len(edges), dtype=bool)
        centre = self.walk.centre[edges]  # (W, 2)
        dx = centre[:, None, 0] - vehicles[None, :, 0]  # (W, K)
        dy = centre[:, None, 1] - vehicles[None, :, 1]
        d = np.hypot(dx, dy)
        towards = dx * np.cos(headings) + dy * np.sin(headings) > 0
        blocked = (d < self.cfg.clearance) | (
            towards & ((d - self.cfg.clearance) < speeds * self.cfg.gap_time)
        )
        return ~blocked.any(axis=1)

    def step(self, dt: float, vehicles: np.ndarray, speeds: np.ndarray, headings: np.ndarray) -> None:
        """Advance by ``dt`` [s]; ``vehicles`` (K, 2) [m], their ``speeds`` [m/s] and ``headings``
        [rad] decide when a pedestrian at a kerb may cross."""
        if self.n == 0:
            return
        wait = (self.waiting & ~self.down).nonzero()[0]
        if len(wait):
            self.waiting[wait] = ~self._roads_clear(self.edge[wait], vehicles, speeds, headings)
        moving = ~(self.waiting | self.down)
        self.s = np.where(moving, self.s + self.speed * dt, self.s)
        length = self.walk.length[self.edge]
        ends = (moving & (self.s >= length)).nonzero()[0]
        for i in ends:
            self._next_edge(int(i))
        self.xy = self._positions(None if len(ends) else length)

    def _next_edge(self, i: int) -> None:
        e = int(self.edge[i])
        options = self.walk.out[int(self.walk.dst[e])]
        back = self.walk.reverse[e]
        if len(options) > 1:
            options = options[options != back]
        nxt = int(options[self.rng.integers(len(options))])
        self.edge[i], self.s[i] = nxt, 0.0
        self.waiting[i] = bool(self.walk.crossing[nxt])  # looks before stepping off the kerb

    def velocity(self) -> np.ndarray:
        """(n, 2) [m/s]: along the current edge; zero while waiting at a kerb or fallen."""
        return self.walk.unit[self.edge] * np.where(self.waiting | self.down, 0.0, self.speed)[:, None]

    def on_road(self) -> np.ndarray:
        """(n,) bool: crossing (past the kerb) or fallen; the others walk sidewalks, clear of every lane."""
        return (self.walk.crossing[self.edge] & ~self.waiting) | self.down
