"""The lane graph of a network town: lane chains along curved roads, one connector arc per
(incoming lane, outgoing lane) at a junction, and at a roundabout entry arcs, ring pieces and exit
arcs. Every piece has constant curvature, so ``LaneGraph``'s poses, lookups, spawn points and
conflicts work unchanged; only the construction differs.

``lane_of[(road, from_node)]`` is the *last* piece of that direction's chain (the one that arrives
at the junction, as in the grid where a chain is one piece); ``chain_of`` holds the whole chain.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from sncm.simulator.lanes import LaneGraph, Turn
from sncm.simulator.network import (
    NetworkLayout,
    Seg,
    connector_arc,
    offset_path,
    reverse_path,
    seg_end,
    signed_angle,
    trim_path,
    turn_of_angle,
)


def _turn(angle_deg: float) -> Turn:
    return Turn(turn_of_angle(angle_deg))


class NetworkLaneGraph(LaneGraph):
    """``LaneGraph`` of a ``NetworkLayout`` (see the module docstring)."""

    def __init__(self, layout: NetworkLayout) -> None:
        self.layout = layout
        self.pieces = []
        self.lane_of: dict[tuple[int, int], int] = {}
        self.chain_of: dict[tuple[int, int], list[int]] = {}
        self.connectors_at: dict[int, list[int]] = {n: [] for n in range(len(layout.nodes))}
        self._succ: dict[int, list[int]] = defaultdict(list)
        self._ring_upstream: list[tuple[int, int]] = []
        self._build_lanes()
        for n in range(len(layout.nodes)):
            if n in layout.roundabouts:
                self._build_roundabout(n)
            else:
                self._build_junction(n)
        self.successors = [list(self._succ[i]) for i in range(len(self.pieces))]
        self._arrays()
        self.conflicts = self._conflicts()
        for entry, upstream in self._ring_upstream:  # an entry waits for ring traffic about to pass it
            self.conflicts[entry, upstream] = self.conflicts[upstream, entry] = True

    def _add_seg(self, seg: Seg, **kw) -> int:
        x0, y0, h0, length, k = seg
        return self._add(
            start=(float(x0), float(y0)), heading=float(h0), length=float(length), curvature=float(k), **kw
        )

    def _build_lanes(self) -> None:
        lay, off = self.layout, self.layout.lane_width / 2
        for r, (a, b) in enumerate(lay.roads):
            for u, v in ((a, b), (b, a)):
                centre = list(lay.paths[r]) if u == a else reverse_path(list(lay.paths[r]))
                lane = trim_path(offset_path(centre, off), lay.reach[u], lay.reach[v])
                chain = [self._add_seg(seg, road=r, from_node=u, to_node=v) for seg in lane]
                for p, q in zip(chain, chain[1:], strict=False):
                    self._succ[p].append(q)
                self.chain_of[(r, u)] = chain
                self.lane_of[(r, u)] = chain[-1]

    def _other(self, road: int, node: int) -> int:
        a, b = self.layout.roads[road]
        return b if a == node else a

    def _build_junction(self, n: int) -> None:
        lay = self.layout
        arms = lay.arms(n)
        c, reach, off = lay.nodes[n], lay.reach[n], lay.lane_width / 2
        for r_in, a_in in arms:
            lane_in = self.lane_of[(r_in, self._other(r_in, n))]
            for r_out, a_out in arms:
                if r_out == r_in:
                    continue  # no U-turns
                seg = connector_arc(c, a_in, a_out, reach, off)
                angle = math.degrees(seg[3] * seg[4])
                idx = self._add_seg(
                    seg, road=-1, from_node=n, to_node=n, turn=_turn(angle), at_junction=len(arms) >= 3
                )
                lane_out = self.chain_of[(r_out, n)][0]
                end, start = np.array(seg_end(seg)[:2]), np.array(self.pieces[lane_out].start)
                assert np.allclose(end, start, atol=1e-6), (lay.node_names[n], end, start)
                self.connectors_at[n].append(idx)
                self._succ[lane_in].append(idx)
                self._succ[idx].append(lane_out)

    def _build_roundabout(self, n: int) -> None:
        lay, ring = self.layout, self.layout.roundabouts[n]
        c, off, th, rr, re = (
            lay.nodes[n],
            lay.lane_width / 2,
            ring.entry_angle,
            ring.radius,
            ring.entry_radius,
        )
        arms = sorted(lay.arms(n), key=lambda ra: math.atan2(ra[1][1], ra[1][0]))
        alpha = [math.atan2(d[1], d[0]) for _, d in arms]
        sweep = math.pi / 2 - th

        def on_ring(phi: float, length: float) -> Seg:
            p = c + rr * np.array([math.cos(phi), math.sin(phi)])
            return (float(p[0]), float(p[1]), phi + math.pi / 2, length, 1.0 / rr)

        def add(seg: Seg, turn: Turn) -> int:
            idx = self._add_seg(seg, road=-1, from_node=n, to_node=n, turn=turn, at_junction=True)
            self.connectors_at[n].append(idx)
            return idx

        entry, exit_, passing, between = [], [], [], []
        for _ra, a in zip(arms, alpha, strict=True):
            rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
            p0 = c + rot @ np.array([ring.reach, off])
            entry.append(add((float(p0[0]), float(p0[1]), a + math.pi, re * sweep, -1.0 / re), Turn.RIGHT))
            q = c + rr * np.array([math.cos(a - th), math.sin(a - th)])
            exit_.append(
                add((float(q[0]), float(q[1]), a - th + math.pi / 2, re * sweep, -1.0 / re), Turn.RIGHT)
            )
            passing.append(add(on_ring(a - th, rr * 2 * th), _turn(math.degrees(2 * th))))
        for k, a in enumerate(alpha):
            gap = (alpha[(k + 1) % len(alpha)] - th - (a + th)) % (2 * math.pi)
            between.append(add(on_ring(a + th, rr * gap), _turn(math.degrees(gap))))
        for k, (r, _d) in enumerate(arms):
            lane_in = self.lane_of[(r, self._other(r, n))]
            lane_out = self.chain_of[(r, n)][0]
            nxt = (k + 1) % len(arms)
            self._ring_upstream.append((entry[k], between[k - 1]))
            self._succ[lane_in].append(entry[k])
            self._succ[entry[k]].append(between[k])
            self._succ[passing[k]].append(between[k])
            self._succ[between[k]] += [exit_[nxt], passing[nxt]]
            self._succ[exit_[k]].append(lane_out)
            for a_piece, b_piece in ((exit_[k], lane_out), (entry[k], between[k]), (between[k], exit_[nxt])):
                end, start = np.array(seg_end(self._seg(a_piece))[:2]), np.array(self.pieces[b_piece].start)
                assert np.allclose(end, start, atol=1e-6), (lay.node_names[n], a_piece, b_piece, end, start)

    def _seg(self, piece: int) -> Seg:
        p = self.pieces[piece]
        return (p.start[0], p.start[1], p.heading, p.length, p.curvature)

    # -- passages through a junction ---------------------------------------------------------------
    def exits(self, lane: int) -> list[dict]:
        """Every way through the junction ahead of ``lane`` (the last piece of a chain): the
        connector pieces in order, the exit lane, the heading change [deg] from the end of ``lane``
        to the start of the exit lane (> 0 = left) and the turn it makes under CARLA's rule."""
        out = []
        end_heading = seg_end(self._seg(lane))[2]

        def walk(piece: int, chain: tuple[int, ...]) -> None:
            for nxt in self.successors[piece]:
                if self.pieces[nxt].is_connector:
                    if nxt not in chain:
                        walk(nxt, (*chain, nxt))
                else:
                    angle = signed_angle(end_heading, self.pieces[nxt].heading)
                    out.append({"pieces": chain, "exit_lane": nxt, "angle": angle, "turn": _turn(angle)})

        walk(lane, ())
        return out
