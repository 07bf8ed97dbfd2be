"""Other vehicles: they drive the lane graph's centre lines, pick a random exit at each junction,
keep their distance to whatever is ahead, and take turns at junctions (numpy, vectorised).

A vehicle is a (piece, s) pair moved along its lane at a speed set by a simple rule: cruise, slow
for turns, brake for the nearest vehicle or pedestrian in a cone ahead, and stop at the stop line
until the junction lets it in. Junction access is a reservation of one connector; two vehicles
never hold conflicting connectors (``LaneGraph.conflicts``), and the ego car takes part through a
request/grant "claim" so traffic neither cuts in front of it nor starves it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sncm.simulator.kinematics import CAR_LENGTH, CAR_WIDTH
from sncm.simulator.lanes import LaneGraph, LanePose

STOP_LINE_OFFSET = 7.0  # [m] before a lane's end where a waiting car's centre stops
EGO = -1  # vehicle id of the ego car in claims


@dataclass(frozen=True)
class TrafficConfig:
    """How traffic drives. Speeds [m/s], accelerations [m/s^2], distances [m]."""

    cruise_speed: tuple[float, float] = (6.0, 8.5)
    accel: float = 2.0
    brake: float = 4.0  # comfortable deceleration when planning a stop
    max_brake: float = 8.0  # the hardest a car can brake in one step
    min_gap: float = 2.5  # bumper to bumper when stopped
    look_ahead: float = 25.0
    reserve_distance: float = 12.0  # ask for a junction this far before its connector
    lateral_accel: float = 2.0  # through turns
    lateral_margin: float = (
        0.4  # an obstacle this close beside the car's path (beyond both half widths) is ahead
    )
    spawn_clearance: float = 25.0  # no traffic spawns this close to the ego's start

    def __post_init__(self) -> None:
        lo, hi = self.cruise_speed
        if not 0 < lo <= hi:
            raise ValueError(f"TrafficConfig.cruise_speed must be 0 < low <= high, got {self.cruise_speed}")
        for name in (
            "accel",
            "brake",
            "max_brake",
            "min_gap",
            "look_ahead",
            "reserve_distance",
            "lateral_accel",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"TrafficConfig.{name} must be > 0, got {getattr(self, name)}")


@dataclass
class EgoClaim:
    """The ego car's turn at a junction: ``granted`` once no conflicting reservation remains."""

    node: int
    piece: int | None  # the connector it will use; None blocks every connector of the node
    granted: bool = False
    pieces: tuple[int, ...] = ()  # every connector of its passage when several (a roundabout), else empty


class Traffic:
    """``n`` vehicles on ``graph``; ``step`` moves them by ``dt`` seconds."""

    def __init__(
        self,
        graph: LaneGraph,
        rng: np.random.Generator,
        n: int,
        start: LanePose | None = None,
        config: TrafficConfig | None = None,
    ) -> None:
        self.graph, self.rng, self.cfg = graph, rng, config or TrafficConfig()
        self._junction = np.array([p.at_junction for p in graph.pieces])
        self._tables()
        spawns = graph.spawn_points(spacing=CAR_LENGTH + 5.5)
        if start is not None:
            spawns = [p for p in spawns if np.hypot(p.x - start.x, p.y - start.y) > self.cfg.spawn_clearance]
        if n > len(spawns):
            raise ValueError(f"cannot place {n} vehicles: this town has {len(spawns)} free spawn points")
        picks = rng.choice(len(spawns), size=n, replace=False) if n else np.zeros(0, dtype=int)
        self.piece = np.array([spawns[i].piece for i in picks], dtype=np.int64)
        self.s = np.array([spawns[i].s for i in picks], dtype=np.float64)
        self.v = np.zeros(n)
        lo, hi = self.cfg.cruise_speed
        self.cruise = rng.uniform(lo, hi, n)
        self.colour = rng.integers(0, 1 << 16, n)  # the renderer picks a paint from this
        self.next_piece = np.array([self._choose(p) for p in self.piece], dtype=np.int64)
        self.reservations: dict[int, dict[int, int]] = {}  # node -> {vehicle: connector}
        self.x, self.y, self.h = graph.poses(self.piece, self.s) if n else (np.zeros(0),) * 3

    @property
    def n(self) -> int:
        return len(self.piece)

    def _tables(self) -> None:
        """Per-piece values a step gathers by piece index in one ``np.take`` (rows of ``_by_piece``):
        the pose terms of ``constant_curvature_pose``, the length and the speed limit of the curve
        (inf on straights), computed by the same operations as per vehicle, so the values are the same."""
        g, cfg = self.graph, self.cfg
        kappa = np.abs(g.curvature)
        v_curve = np.full(len(kappa), np.inf)
        turning = kappa > 1e-6
        v_curve[turning] = np.sqrt(cfg.lateral_accel / kappa[turning])
        small = np.abs(g.curvature) < 1e-9
        self._small = small
        self._by_piece = np.stack(
            [
                g.start_xy[:, 0],
                g.start_xy[:, 1],
                g.start_heading,
                g.curvature,
                np.where(small, 1.0, g.curvature),
                np.cos(g.start_heading),
                np.sin(g.start_heading),
                g.length,
                v_curve,
                v_curve**2,
            ]
        )
        self._asks_from = ~g.is_connector  # a car on a lane (not a connector) asks for the junction ahead
        self._ring_merges()

    def _ring_merges(self) -> None:
        """Roundabouts: ``_merge[p]`` is the entry arc that joins ring piece ``p`` (-1 for none), and
        ``_yields[p]`` says a car on ring piece ``p`` must let a car already on (or granted) that
        entry in first. None when the town has no roundabout (the grid towns)."""
        g = self.graph
        merge = np.full(len(g.pieces), -1, dtype=np.int64)
        for p in g.pieces:
            entering = p.is_connector and any(not g.pieces[q].is_connector for q in self._preds(p.index))
            if entering:
                for q in g.successors[p.index]:
                    if g.pieces[q].is_connector:
                        merge[q] = p.index
        if not np.any(merge >= 0):
            self._merge = None
            return
        self._merge = merge
        self._yields = np.array(
            [p.is_connector and any(merge[q] >= 0 for q in g.successors[p.index]) for p in g.pieces]
        )

    def _preds(self, piece: int) -> list[int]:
        if not hasattr(self, "_pred_lists"):
            self._pred_lists: dict[int, list[int]] = {}
            for p, succ in enumerate(self.graph.successors):
                for q in succ:
                    self._pred_lists.setdefault(q, []).append(p)
        return self._pred_lists.get(piece, [])

    def _entry_taken(self, i: int, entry: int, claim: EgoClaim | None) -> bool:
        """Whether another car holds roundabout entry arc ``entry``, or the ego's granted passage uses it."""
        node = self.graph.pieces[entry].from_node
        if any(v != i and c == entry for v, c in self.reservations.get(node, {}).items()):
            return True
        return claim is not None and claim.granted and claim.node == node and entry in claim.pieces

    def _poses(self, rows: np.ndarray, small: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``constant_curvature_pose`` of the vehicles from their gathered rows: x, y, h."""
        x0, y0, h0, kappa, k, c0, s0 = rows[:7]
        h = h0 + kappa * self.s
        x = np.where(small, x0 + self.s * c0, x0 + (np.sin(h) - s0) / k)
        y = np.where(small, y0 + self.s * s0, y0 + (c0 - np.cos(h)) / k)
        return x, y, h

    def _choose(self, piece: int) -> int:
        succ = self.graph.successors[int(piece)]
        return int(succ[self.rng.integers(len(succ))])

    # -- junction access ------------------------------------------------------------------------
    def can_enter(self, node: int, connector: int, who: int, claim: EgoClaim | None) -> bool:
        """Whether ``who`` (a vehicle index, or ``EGO``) may take ``connector`` at ``node`` now."""
        conflicts = self.graph.conflicts
        for other, conn in self.reservations.get(node, {}).items():
            if other != who and conflicts[conn, connector]:
                return False
        if who != EGO and claim is not None and claim.node == node:
            if claim.pieces:
                return not any(conflicts[p, connector] for p in claim.pieces)
            return not (claim.piece is None or conflicts[claim.piece, connector])
        return True

    def _reserve(self, i: int, claim: EgoClaim | None) -> bool:
        conn = int(self.next_piece[i])
        node = self.graph.pieces[conn].from_node
        held = self.reservations.setdefault(node, {})
        if held.get(i) == conn:
            return True
        if self.can_enter(node, conn, i, claim):
            held[i] = conn
            return True
        return False

    def _release(self, i: int, connector: int) -> None:
        node = self.graph.pieces[connector].from_node
        self.reservations.get(node, {}).pop(i, None)

    # -- motion ---------------------------------------------------------------------------------
    def _gap_ahead(
        self, obstacles: np.ndarray, half_len: np.ndarray, half_w: np.ndarray, c: np.ndarray, s: np.ndarray
    ) -> np.ndarray:
        """(V,) free distance [m] to the nearest obstacle in each vehicle's cone ahead; ``c``, ``s``:
        cosines and sines of the vehicles' headings."""
        c, s = c[:, None], s[:, None]
        dx = obstacles[None, :, 0] - self.x[:, None]  # (V, K)
        dy = obstacles[None, :, 1] - self.y[:, None]
        fwd = dx * c + dy * s
        lat = -dx * s + dy * c
        ahead = (
            (fwd > 0.1)
            & (fwd < self.cfg.look_ahead)
            & (np.abs(lat) < CAR_WIDTH / 2 + half_w[None, :] + self.cfg.lateral_margin)
        )
        gap = np.where(ahead, fwd - CAR_LENGTH / 2 - half_len[None, :], np.inf)
        return gap.min(axis=1) if gap.shape[1] else np.full(self.n, np.inf)

    def _target_speed(
        self, gap: np.ndarray, claim: EgoClaim | None, here: np.ndarray, ahead: np.ndarray
    ) -> np.ndarray:
        """``here``, ``ahead``: the ``_by_piece`` rows of the vehicles' pieces and next pieces."""
        cfg = self.cfg
        v = np.minimum(self.cruise, here[8])  # slower through a turn
        to_end = here[7] - self.s
        # and slow enough to take the next piece's turn
        v = np.minimum(v, np.sqrt(ahead[9] + 2 * cfg.brake * np.maximum(to_end, 0)))
        asking = (
            self._asks_from[self.piece] & (to_end < cfg.reserve_distance) & self._junction[self.next_piece]
        ).nonzero()[0]
        # only the first in line may ask: a reservation held behind a waiting car would block it
        for i in asking:
            first = gap[i] > to_end[i] - STOP_LINE_OFFSET
            if not (first and self._reserve(int(i), claim)):
                gap[i] = min(gap[i], to_end[i] - STOP_LINE_OFFSET)
        if self._merge is not None:  # on a roundabout's ring: a car already entering goes first
            for i in (self._yields[self.piece] & (to_end < cfg.reserve_distance)).nonzero()[0]:
                entry = int(self._merge[self.next_piece[i]])
                if entry >= 0 and self._entry_taken(int(i), entry, claim):
                    gap[i] = min(gap[i], to_end[i] - STOP_LINE_OFFSET)
        stop = np.sqrt(2 * cfg.brake * np.maximum(gap - cfg.min_gap, 0.0))
        return np.minimum(v, stop)

    def step(
        self,
        dt: float,
        obstacles: np.ndarray,
        half_len: np.ndarray,
        half_w: np.ndarray,
        claim: EgoClaim | None,
    ) -> None:
        """Advance every vehicle by ``dt`` [s]. ``obstacles`` (K, 2) [m] are the other things on the
        road (the ego car, pedestrians) with their half sizes along and across [m]."""
        n = self.n
        if n == 0:
            return
        cfg = self.cfg
        here = np.take(self._by_piece, self.piece, axis=1)
        pts = np.empty((n + len(obstacles), 2))
        pts[:n, 0], pts[:n, 1] = self.x, self.y
        pts[n:] = obstacles
        hl, hw = np.empty(len(pts)), np.empty(len(pts))
        hl[:n], hl[n:] = CAR_LENGTH / 2, half_len
        hw[:n], hw[n:] = CAR_WIDTH / 2, half_w
        gap = self._gap_ahead(pts, hl, hw, np.cos(self.h), np.sin(self.h))
        target = self._target_speed(gap, claim, here, np.take(self._by_piece, self.next_piece, axis=1))
        # np.clip(target, lo, hi) is min(max(target, lo), hi); the ufuncs are cheaper than np.clip
        self.v = np.maximum(
            np.minimum(np.maximum(target, self.v - cfg.max_brake * dt), self.v + cfg.accel * dt), 0.0
        )
        self.s = self.s + self.v * dt
        over = (self.s > here[7]).nonzero()[0]
        for i in over:
            self._advance_piece(int(i))
        if len(over):
            here = np.take(self._by_piece, self.piece, axis=1)
        self.x, self.y, self.h = self._poses(here, self._small[self.piece])

    def _advance_piece(self, i: int) -> None:
        while self.s[i] > self.graph.length[self.piece[i]]:
            self.s[i] -= self.graph.length[self.piece[i]]
            old = int(self.piece[i])
            if self.graph.pieces[old].is_connector:
                self._release(i, old)
            nxt = int(self.next_piece[i])
            if self.graph.pieces[nxt].at_junction:
                node = self.graph.pieces[nxt].from_node
                self.reservations.setdefault(node, {})[i] = nxt  # it is in, whatever happened before
            self.piece[i] = nxt
            self.next_piece[i] = self._choose(nxt)

    def holds(self, node: int) -> dict[int, int]:
        """Vehicle -> connector reservations at ``node``."""
        return dict(self.reservations.get(node, {}))
