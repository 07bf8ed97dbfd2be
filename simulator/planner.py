"""Route planning over the lane graph (A*) and the navigation commands along a route.

The command is ``follow_lane`` except near a junction the route passes through: from
``command_distance`` metres before the junction's connector until the connector ends it is
``left``, ``right`` or ``straight`` after the exit the route takes. Corners (two-road bends) offer
no choice and keep ``follow_lane``, as CARLA's planner does.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from sncm.commands import Command
from sncm.errors import InvalidInputError
from sncm.simulator.lanes import SAMPLE_STEP, LaneGraph, LanePose, Turn
from sncm.simulator.network import signed_angle, turn_of_angle

COMMAND_DISTANCE = 20.0  # [m] before a junction's connector where its turn command starts


class NoRouteError(InvalidInputError):
    """The goal cannot be reached from the start along the lanes."""


@dataclass(frozen=True)
class RouteJunction:
    """A connector the route uses: where on the route, at which node, and which way."""

    node: int
    piece: int
    turn: Turn
    at_junction: bool  # False for a corner
    s_begin: float  # [m] along the route
    s_end: float  # [m]
    pieces: tuple[int, ...] = ()  # every connector piece of the passage (several at a roundabout)
    angle: float = 0.0  # [deg] heading change from the entry lane to the exit lane, > 0 = left


class Route:
    """A planned path from a start pose to a goal pose, sampled every ~0.5 m.

    Arrays (N points): ``xy`` (N, 2) [m], ``heading`` (N,) [rad], ``s`` (N,) [m] from the start,
    ``piece`` (N,) lane-graph piece, ``command`` (N,) ``Command`` values.
    """

    def __init__(
        self,
        graph: LaneGraph,
        pieces: list[int],
        start: LanePose,
        goal: LanePose,
        command_distance: float = COMMAND_DISTANCE,
    ) -> None:
        self.graph, self.pieces, self.start, self.goal = graph, pieces, start, goal
        xy, hd, ss, pc = [], [], [], []
        offset = 0.0
        self.junctions: list[RouteJunction] = []
        for k, p in enumerate(pieces):
            piece = graph.pieces[p]
            a = start.s if k == 0 else 0.0
            b = goal.s if k == len(pieces) - 1 else piece.length
            n = max(2, int(np.ceil((b - a) / SAMPLE_STEP)) + 1)
            s_local = np.linspace(a, b, n)
            x, y, h = piece.pose_at(s_local)
            first = 0 if k == 0 else 1  # the previous piece already holds the shared point
            xy.append(np.stack([x, y], axis=1)[first:])
            hd.append(h[first:])
            ss.append(offset + s_local[first:] - a)
            pc.append(np.full(n - first, p))
            if piece.is_connector:
                self._add_connector(k, piece, offset, offset + (b - a))
            offset += b - a
        self.xy = np.concatenate(xy)
        self.heading = np.concatenate(hd)
        self.s = np.concatenate(ss)
        self.piece = np.concatenate(pc)
        self.length = float(offset)
        self.command = self._commands(command_distance)

    def _add_connector(self, k: int, piece, s0: float, s1: float) -> None:
        """A connector piece: a passage of its own, or the next piece of the one before (a roundabout's
        entry arc, ring pieces and exit arc are one passage, its turn by the angle rule from entry to exit)."""
        last = self.junctions[-1] if self.junctions else None
        if (
            last is not None
            and k > 0
            and self.pieces[k - 1] == last.pieces[-1]
            and last.node == piece.from_node
        ):
            pieces = (*last.pieces, piece.index)
            angle = _passage_angle(self.graph, self.pieces, k - len(last.pieces), k)
            turn = Turn(turn_of_angle(angle))
            self.junctions[-1] = RouteJunction(
                last.node, last.piece, turn, last.at_junction, last.s_begin, s1, pieces, angle
            )
            return
        angle = math.degrees(piece.curvature * piece.length)
        self.junctions.append(
            RouteJunction(
                piece.from_node, piece.index, piece.turn, piece.at_junction, s0, s1, (piece.index,), angle
            )
        )

    def _commands(self, lead: float) -> np.ndarray:
        cmd = np.full(len(self.s), int(Command.FOLLOW_LANE), dtype=np.int8)
        prev_end = -np.inf
        for j in self.junctions:
            if j.at_junction:
                begin = max(j.s_begin - lead, prev_end)
                cmd[(self.s >= begin) & (self.s <= j.s_end)] = int(j.turn.command)
                prev_end = j.s_end
        return cmd

    @property
    def n_turns(self) -> int:
        """Left or right turns along the route, corners included."""
        return sum(j.turn is not Turn.STRAIGHT for j in self.junctions)

    @property
    def n_junctions(self) -> int:
        """T or X junctions the route passes (corners excluded)."""
        return sum(j.at_junction for j in self.junctions)

    def command_at(self, index: int) -> Command:
        return Command(int(self.command[index]))

    def stretch_heading_deg(self, index: int) -> float:
        """The route hint at ``index`` (``sncm.wire.ROUTE_HINT_FIELD``): the heading change [deg, > 0 =
        left] the route plans over the run of the command at ``index``, from its first sampled point to
        its last, summed along the route (not wrapped: a roundabout's whole way round counts)."""
        if getattr(self, "_stretch", None) is None:
            turn = np.degrees(np.concatenate([[0.0], np.cumsum(np.diff(np.unwrap(self.heading)))]))
            edges = np.flatnonzero(np.diff(self.command)) + 1
            out = np.empty(len(self.command))
            for a, b in zip(np.r_[0, edges], np.r_[edges, len(self.command)], strict=True):
                out[a:b] = turn[b - 1] - turn[a]
            self._stretch = out
        return float(self._stretch[index])

    def index_at(self, s: float) -> int:
        """Index of the sampled point at or just before route distance ``s`` [m]."""
        return min(max(int(self.s.searchsorted(s, side="right")) - 1, 0), len(self.s) - 1)

    def point_at(self, s: float) -> np.ndarray:
        """(x, y) [m] at route distance ``s``, interpolated between samples."""
        s = min(max(float(s), 0.0), self.length)
        i = min(int(self.s.searchsorted(s, side="right")) - 1, len(self.s) - 2)
        i = max(i, 0)
        s0, s1 = float(self.s[i]), float(self.s[i + 1])
        t = (s - s0) / max(s1 - s0, 1e-9)
        (x0, y0), (x1, y1) = self.xy[i], self.xy[i + 1]
        return np.array([x0 + t * (x1 - x0), y0 + t * (y1 - y0)])

    def project(
        self, x: float, y: float, hint: int = 0, back: int = 10, ahead: int = 80
    ) -> tuple[int, float]:
        """Nearest sampled point to ``(x, y)`` searched around index ``hint``: (index, distance [m])."""
        lo, hi = max(0, hint - back), min(len(self.s), hint + ahead)
        d = np.hypot(self.xy[lo:hi, 0] - x, self.xy[lo:hi, 1] - y)
        k = int(np.argmin(d))
        return lo + k, float(d[k])


def _passage_angle(graph: LaneGraph, pieces: list[int], first: int, last: int) -> float:
    """Heading change [deg] from the lane before connector ``pieces[first]`` to the lane after
    ``pieces[last]`` (the connectors' own ends where the route starts or stops inside them)."""
    before = graph.pieces[pieces[first - 1]] if first > 0 else graph.pieces[pieces[first]]
    h0 = before.heading + before.curvature * before.length if first > 0 else before.heading
    after = graph.pieces[pieces[last + 1]] if last + 1 < len(pieces) else graph.pieces[pieces[last]]
    h1 = after.heading if last + 1 < len(pieces) else after.heading + after.curvature * after.length
    return signed_angle(h0, h1)


def _route_pieces(graph: LaneGraph, start: LanePose, goal: LanePose) -> list[int]:
    """A* over pieces; the cost is metres driven, the heuristic the straight-line distance."""
    if start.piece == goal.piece and goal.s >= start.s:
        return [start.piece]
    gx, gy = goal.x, goal.y
    first = graph.pieces[start.piece].length - start.s
    heap: list[tuple[float, float, int]] = []
    came: dict[int, int] = {}
    best: dict[int, float] = {}
    for nxt in graph.successors[start.piece]:
        g = first
        if g < best.get(nxt, np.inf):
            best[nxt], came[nxt] = g, start.piece
            heapq.heappush(heap, (g + _h(graph, nxt, gx, gy), g, nxt))
    while heap:
        _f, g, p = heapq.heappop(heap)
        if g > best.get(p, np.inf):
            continue
        if p == goal.piece:
            path, cur = [p], came[p]
            while cur != start.piece:
                path.append(cur)
                cur = came[cur]
            return [start.piece, *path[::-1]]
        for nxt in graph.successors[p]:
            g2 = g + graph.pieces[p].length
            if g2 < best.get(nxt, np.inf):
                best[nxt], came[nxt] = g2, p
                heapq.heappush(heap, (g2 + _h(graph, nxt, gx, gy), g2, nxt))
    raise NoRouteError(f"no route from piece {start.piece} to piece {goal.piece}")


def _h(graph: LaneGraph, piece: int, gx: float, gy: float) -> float:
    sx, sy = graph.start_xy[piece]
    return float(np.hypot(gx - sx, gy - sy))


def plan_route(
    graph: LaneGraph, start: LanePose, goal: LanePose, command_distance: float = COMMAND_DISTANCE
) -> Route:
    """The shortest route from ``start`` to ``goal`` along the lanes (raises ``NoRouteError``)."""
    for what, pose in (("start", start), ("goal", goal)):
        if not 0 <= pose.piece < len(graph.pieces):
            raise InvalidInputError(
                f"piece {pose.piece} does not exist (0..{len(graph.pieces) - 1})", where=what
            )
    return Route(graph, _route_pieces(graph, start, goal), start, goal, command_distance)
