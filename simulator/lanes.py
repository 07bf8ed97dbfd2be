"""The lane graph: directed lane centre lines ("pieces") and how they connect.

Every road carries one lane per direction, its centre line half a lane right of the road's centre
(right-hand traffic). A lane piece runs between the junction areas of its two nodes; inside each
junction area, connector pieces join every incoming lane to every outgoing lane except the one
back (no U-turns): straight lines, or quarter circles for left and right turns. Each piece has
constant curvature, so a pose along it has a closed form (``pose_at``), vectorised over many
(piece, s) pairs at once for traffic.

Conventions: x east, y north, heading [rad] counter-clockwise from +x, curvature [1/m] positive
to the left.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from sncm.commands import Command
from sncm.simulator.layout import Layout

SAMPLE_STEP = 0.5  # [m] spacing of sampled centre-line points
CONFLICT_DISTANCE = 2.5  # [m] connectors closer than this somewhere cannot be used at once
SPAWN_MARGIN_START = 8.0  # [m] after a lane's start (clear of the crosswalk)
SPAWN_MARGIN_END = 12.0  # [m] before a lane's end (clear of the stop line)


class Turn(Enum):
    """The manoeuvre a connector makes, or the exit a vehicle took at a junction.

    ``OFF_ROAD`` and ``NO_EXIT`` are outcomes of a passage only, never a connector's turn: the car
    left the junction area onto the sidewalk or grass (e.g. straight over the kerb at a T's stem),
    or it never left the area (stall, collision, time-out)."""

    STRAIGHT = "straight"
    LEFT = "left"
    RIGHT = "right"
    U_TURN = "u_turn"
    OFF_ROAD = "off_road"
    NO_EXIT = "no_exit"

    @property
    def command(self) -> Command | None:
        """The navigation command naming this exit (None for a U-turn)."""
        return {Turn.STRAIGHT: Command.STRAIGHT, Turn.LEFT: Command.LEFT, Turn.RIGHT: Command.RIGHT}.get(self)


def turn_between(d_in: np.ndarray, d_out: np.ndarray) -> Turn:
    """The turn from travel direction ``d_in`` to ``d_out`` (unit 2-vectors)."""
    cross = d_in[0] * d_out[1] - d_in[1] * d_out[0]
    dot = float(d_in @ d_out)
    if dot > 0.7:
        return Turn.STRAIGHT
    if dot < -0.7:
        return Turn.U_TURN
    return Turn.LEFT if cross > 0 else Turn.RIGHT


def right_of(d: np.ndarray) -> np.ndarray:
    """``d`` turned 90 degrees clockwise: the right-hand side for a traveller along ``d``."""
    return np.array([d[1], -d[0]])


@dataclass(frozen=True)
class Piece:
    """A directed stretch of lane centre line of constant curvature."""

    index: int
    start: tuple[float, float]  # [m]
    heading: float  # [rad] at the start
    length: float  # [m]
    curvature: float  # [1/m], > 0 turns left
    road: int  # road index, -1 for a connector
    from_node: int
    to_node: int  # equal to from_node for a connector
    turn: Turn | None = None  # connectors only
    at_junction: bool = False  # connector of a T or X junction (not a corner)

    @property
    def is_connector(self) -> bool:
        return self.road < 0

    def pose_at(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, heading) at arc length ``s`` [m] from the start."""
        return constant_curvature_pose(
            self.start[0], self.start[1], self.heading, self.curvature, np.asarray(s)
        )

    def sample(self, step: float = SAMPLE_STEP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Evenly spaced (s, xy (N, 2), heading) along the piece, both ends included."""
        n = max(2, int(np.ceil(self.length / step)) + 1)
        s = np.linspace(0.0, self.length, n)
        x, y, h = self.pose_at(s)
        return s, np.stack([x, y], axis=1), h


def constant_curvature_pose(x0, y0, h0, kappa, s):
    """Pose after arc length ``s`` along a path of constant curvature ``kappa`` (arrays broadcast)."""
    h = h0 + kappa * s
    small = np.abs(kappa) < 1e-9
    k = np.where(small, 1.0, kappa)
    x = np.where(small, x0 + s * np.cos(h0), x0 + (np.sin(h) - np.sin(h0)) / k)
    y = np.where(small, y0 + s * np.sin(h0), y0 + (np.cos(h0) - np.cos(h)) / k)
    return x, y, h


@dataclass(frozen=True)
class LanePose:
    """A pose on a lane centre line: where episodes start and end."""

    piece: int
    s: float  # [m] along the piece
    x: float  # [m]
    y: float  # [m]
    heading: float  # [rad]


class LaneGraph:
    """Lane and connector pieces of a layout, their successors, and vectorised pose lookup."""

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self.pieces: list[Piece] = []
        self.lane_of: dict[tuple[int, int], int] = {}  # (road, from_node) -> lane piece
        self._build_lanes()
        self.connectors_at: dict[int, list[int]] = {n: [] for n in range(len(layout.nodes))}
        self._build_connectors()
        self.successors: list[list[int]] = [self._successors(p) for p in self.pieces]
        self._arrays()
        self.conflicts = self._conflicts()

    # -- construction -------------------------------------------------------------------------
    def _add(self, **kw) -> int:
        piece = Piece(index=len(self.pieces), **kw)
        self.pieces.append(piece)
        return piece.index

    def _build_lanes(self) -> None:
        lay, reach, off = self.layout, self.layout.junction_reach, self.layout.lane_width / 2
        for r, (a, b) in enumerate(lay.roads):
            for u, v in ((a, b), (b, a)):
                pu, pv = lay.nodes[u], lay.nodes[v]
                d = (pv - pu) / np.linalg.norm(pv - pu)
                start = pu + reach * d + off * right_of(d)
                length = float(np.linalg.norm(pv - pu)) - 2 * reach
                idx = self._add(
                    start=(float(start[0]), float(start[1])),
                    heading=float(np.arctan2(d[1], d[0])),
                    length=length,
                    curvature=0.0,
                    road=r,
                    from_node=u,
                    to_node=v,
                )
                self.lane_of[(r, u)] = idx

    def _build_connectors(self) -> None:
        lay, reach, off = self.layout, self.layout.junction_reach, self.layout.lane_width / 2
        for n in range(len(lay.nodes)):
            arms = lay.arms(n)
            junction = len(arms) >= 3
            c = lay.nodes[n]
            for _r_in, a_in in arms:
                d_in = -a_in  # travelling towards the node
                p0 = c - reach * d_in + off * right_of(d_in)
                for _r_out, d_out in arms:
                    turn = turn_between(d_in, d_out)
                    if turn is Turn.U_TURN:
                        continue
                    p1 = c + reach * d_out + off * right_of(d_out)
                    if turn is Turn.STRAIGHT:
                        length, kappa = float(np.linalg.norm(p1 - p0)), 0.0
                    else:
                        radius = float(abs((p1 - p0) @ d_in))  # a quarter circle
                        length = radius * np.pi / 2
                        kappa = (1.0 if turn is Turn.LEFT else -1.0) / radius
                    idx = self._add(
                        start=(float(p0[0]), float(p0[1])),
                        heading=float(np.arctan2(d_in[1], d_in[0])),
                        length=length,
                        curvature=kappa,
                        road=-1,
                        from_node=n,
                        to_node=n,
                        turn=turn,
                        at_junction=junction,
                    )
                    self.connectors_at[n].append(idx)

    def _successors(self, piece: Piece) -> list[int]:
        end = np.array(self.end_pose(piece.index)[:2])
        if piece.is_connector:
            candidates = self._lanes_from(piece.from_node)
        else:
            candidates = self.connectors_at[piece.to_node]
        return [i for i in candidates if np.allclose(self.pieces[i].start, end, atol=1e-6)]

    def _lanes_from(self, node: int) -> list[int]:
        return [i for (_r, u), i in self.lane_of.items() if u == node]

    def _arrays(self) -> None:
        p = self.pieces
        self.start_xy = np.array([q.start for q in p])  # (P, 2)
        self.start_heading = np.array([q.heading for q in p])
        self.curvature = np.array([q.curvature for q in p])
        self.length = np.array([q.length for q in p])
        self.is_connector = np.array([q.is_connector for q in p])

    def _conflicts(self) -> np.ndarray:
        """(P, P) bool: connectors of one node whose paths come within ``CONFLICT_DISTANCE``."""
        out = np.zeros((len(self.pieces), len(self.pieces)), dtype=bool)
        for conns in self.connectors_at.values():
            pts = {c: self.pieces[c].sample(1.0)[1] for c in conns}
            for i in conns:
                for j in conns:
                    d = np.linalg.norm(pts[i][:, None, :] - pts[j][None, :, :], axis=2)
                    out[i, j] = i == j or bool(d.min() < CONFLICT_DISTANCE)
        return out

    # -- queries ------------------------------------------------------------------------------
    def end_pose(self, piece: int) -> tuple[float, float, float]:
        x, y, h = self.pieces[piece].pose_at(self.pieces[piece].length)
        return float(x), float(y), float(h)

    def poses(self, pieces: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised (x, y, heading) for arrays of piece indices and arc lengths [m]."""
        return constant_curvature_pose(
            self.start_xy[pieces, 0],
            self.start_xy[pieces, 1],
            self.start_heading[pieces],
            self.curvature[pieces],
            s,
        )

    def lane_pose(self, piece: int, s: float) -> LanePose:
        """The ``LanePose`` at ``s`` [m] along ``piece`` (clamped to the piece)."""
        s = float(np.clip(s, 0.0, self.pieces[piece].length))
        x, y, h = self.pieces[piece].pose_at(s)
        return LanePose(piece=piece, s=s, x=float(x), y=float(y), heading=float(h))

    def lane_pieces(self) -> list[int]:
        return [p.index for p in self.pieces if not p.is_connector]

    def spawn_points(self, spacing: float = 10.0) -> list[LanePose]:
        """Poses on lane centre lines every ``spacing`` m, clear of junctions, stop lines and crosswalks."""
        out = []
        for i in self.lane_pieces():
            length = self.pieces[i].length
            for s in np.arange(SPAWN_MARGIN_START, length - SPAWN_MARGIN_END + 1e-9, spacing):
                out.append(self.lane_pose(i, float(s)))
        return out

    def locate(self, x: float, y: float, heading: float, max_offset: float = 2.5) -> tuple[int, float] | None:
        """The piece (and arc length on it) whose centre line is nearest ``(x, y)`` and runs within
        60 degrees of ``heading``; None if no piece is within ``max_offset`` m."""
        px, py = self.start_xy[:, 0], self.start_xy[:, 1]
        h0, k = self.start_heading, self.curvature
        dx, dy = x - px, y - py
        straight = np.abs(k) < 1e-9
        along = dx * np.cos(h0) + dy * np.sin(h0)
        lateral = -dx * np.sin(h0) + dy * np.cos(h0)
        # arcs: centre at start + left normal / k
        r = np.where(straight, 1.0, 1.0 / np.where(straight, 1.0, k))
        cx, cy = px - r * np.sin(h0), py + r * np.cos(h0)
        ang0 = np.arctan2(py - cy, px - cx)
        ang = np.arctan2(y - cy, x - cx)
        sweep = np.mod((ang - ang0) * np.sign(r) + np.pi, 2 * np.pi) - np.pi
        arc_s = sweep * np.abs(r)
        arc_off = np.hypot(x - cx, y - cy) - np.abs(r)
        s = np.where(straight, along, arc_s)
        off = np.where(straight, np.abs(lateral), np.abs(arc_off))
        h_at = h0 + k * s
        ok = (s >= -0.5) & (s <= self.length + 0.5) & (off <= max_offset) & (np.cos(h_at - heading) > 0.5)
        if not ok.any():
            return None
        best = int(np.argmin(np.where(ok, off, np.inf)))
        return best, float(np.clip(s[best], 0.0, self.length[best]))
