"""The ground of a network town: surface labels, road markings, the walking network and the
roadside objects, all laid along the lane graph's pieces.

Instead of the grid's rectangles, every surface is *stamped*: points are laid densely (half a
raster cell apart) over a band across a piece -- ``lateral`` metres right of its centre line, over
its whole length -- and the cells they fall in get the label. Lanes carry their heading (one of 32
directions, ``roadmap.LANE_DIR0 + k``), so the opposite-lane test works on curves; connectors and
ring pieces are junction tarmac; sidewalks run along the right of every lane and round each
junction's corners (the connector from an arm to the next arm counter-clockwise); what nothing
covers is grass (also a roundabout's island and the splitter islands between its entry and exit
arcs).
"""

from __future__ import annotations

import math

import numpy as np

from sncm.simulator.decor import BUILDING_DEPTH, BUILDING_GAP, BUILDING_WIDTH, TREE_HEIGHT, Decor, _free
from sncm.simulator.network import Seg, offset_path, sample_path, seg_pose
from sncm.simulator.pedestrians import WalkGraph
from sncm.simulator.roadmap import (
    GRASS,
    JUNCTION,
    LANE_DIR0,
    MAP_RESOLUTION,
    N_LANE_DIRECTIONS,
    SIDEWALK,
    Grid,
    RoadMap,
)

CONNECTOR_HALF = 2.0  # [m] of tarmac either side of a connector's centre line
RING_INNER_APRON = 1.0  # [m] of extra tarmac inside a roundabout's lane
WALK_FROM_LANE = 3.25  # [m] right of a lane's centre line: the sidewalk's centre line
CROSSWALK_FROM_END = 2.0  # [m] from a lane's junction end to the middle of its crosswalk


def piece_seg(lanes, piece: int) -> Seg:
    p = lanes.pieces[piece]
    return (p.start[0], p.start[1], p.heading, p.length, p.curvature)


def stamp(lab: np.ndarray, grid: Grid, seg: Seg, lat0: float, lat1: float, value, s_range=None) -> None:
    """Set the cells under the band [lat0, lat1] (right of the centre line) of ``seg`` to ``value``
    (a label, or ``"heading"``: the lane label of the heading at each point)."""
    step = grid.res * 0.5
    a, b = s_range or (0.0, seg[3])
    if b <= a:
        return
    lat = np.linspace(lat0, lat1, max(2, math.ceil((lat1 - lat0) / step) + 1))
    spread = 1.0 + abs(seg[4]) * max(abs(lat0), abs(lat1))
    s = np.linspace(a, b, max(2, math.ceil((b - a) * spread / step) + 1))
    x, y, h = seg_pose(seg, s)
    x, y, h = np.broadcast_to(x, s.shape), np.broadcast_to(y, s.shape), np.broadcast_to(h, s.shape)
    sin, cos = np.sin(h)[:, None], np.cos(h)[:, None]
    j = np.floor((x[:, None] + lat[None, :] * sin - grid.x0) / grid.res).astype(np.int64)
    i = np.floor((y[:, None] - lat[None, :] * cos - grid.y0) / grid.res).astype(np.int64)
    ok = (i >= 0) & (i < grid.height) & (j >= 0) & (j < grid.width)
    if isinstance(value, str):
        k = (
            np.round(np.mod(h, 2 * np.pi) / (2 * np.pi / N_LANE_DIRECTIONS)).astype(np.int64)
            % N_LANE_DIRECTIONS
        )
        val = np.broadcast_to((LANE_DIR0 + k)[:, None], ok.shape)[ok].astype(lab.dtype)
    else:
        val = value
    lab[i[ok], j[ok]] = val


def corner_chains(layout, lanes) -> list[tuple[int, tuple[int, ...], int]]:
    """(incoming lane, connector pieces, outgoing lane) hugging each corner of every node: from each
    arm to the next arm counter-clockwise."""
    out = []
    for n in range(len(layout.nodes)):
        arms = sorted(layout.arms(n), key=lambda ra: math.atan2(ra[1][1], ra[1][0]))
        for k, (r, _d) in enumerate(arms):
            r_next = arms[(k + 1) % len(arms)][0]
            a, b = layout.roads[r]
            lane_in = lanes.lane_of[(r, b if a == n else a)]
            for e in lanes.exits(lane_in):
                if lanes.pieces[e["exit_lane"]].road == r_next:
                    out.append((lane_in, e["pieces"], e["exit_lane"]))
                    break
    return out


def network_labels(layout, lanes, grid: Grid) -> np.ndarray:
    """(height, width) uint8 labels of ``grid`` (codes of ``roadmap``; lanes by heading)."""
    lab = np.full((grid.height, grid.width), GRASS, dtype=np.uint8)
    half, sw = layout.lane_width / 2, layout.sidewalk_width
    lane_ids = [p.index for p in lanes.pieces if not p.is_connector]
    for i in lane_ids:
        stamp(lab, grid, piece_seg(lanes, i), half, half + sw, SIDEWALK)
    for _lane_in, chain, _lane_out in corner_chains(layout, lanes):
        for c in chain:
            stamp(lab, grid, piece_seg(lanes, c), CONNECTOR_HALF, CONNECTOR_HALF + sw, SIDEWALK)
    for i in lane_ids:
        stamp(lab, grid, piece_seg(lanes, i), -half, half, "heading")
    for n, conns in lanes.connectors_at.items():
        ring = n in layout.roundabouts
        for c in conns:
            p = lanes.pieces[c]
            on_ring = ring and p.curvature > 0
            inner = CONNECTOR_HALF + (RING_INNER_APRON if on_ring else 0.0)
            stamp(lab, grid, piece_seg(lanes, c), -inner, CONNECTOR_HALF, JUNCTION)
    corners: dict[int, list] = {}
    for lane_in, chain, _lane_out in corner_chains(layout, lanes):
        corners.setdefault(lanes.pieces[lane_in].to_node, []).append(chain)
    for n, chains in corners.items():
        if n not in layout.roundabouts:  # islands there are meant
            _fill_junction(lab, grid, lanes, layout.nodes[n], layout.reach[n], chains)
    return lab


def _fill_junction(lab: np.ndarray, grid: Grid, lanes, centre: np.ndarray, reach: float, chains) -> None:
    """Tarmac over what lies inside the kerbs of a junction (the outer edges of its corner
    connectors, arm to arm): the gaps between connectors' bands."""
    ring = [
        sample_path(offset_path([piece_seg(lanes, c)], CONNECTOR_HALF), 1.0)[1]
        for chain in chains
        for c in chain
    ]
    poly = np.concatenate(ring)
    rows = grid.rows(centre[1] - reach - 3, centre[1] + reach + 3)
    cols = grid.cols(centre[0] - reach - 3, centre[0] + reach + 3)
    block = lab[rows, cols]
    todo = np.nonzero(block <= SIDEWALK)
    if not len(todo[0]):
        return
    y = grid.y0 + (rows.start + todo[0] + 0.5) * grid.res
    x = grid.x0 + (cols.start + todo[1] + 0.5) * grid.res
    inside = np.zeros(len(x), dtype=bool)
    x0, y0 = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    for k in range(len(poly)):  # even-odd rule, one edge at a time over every cell
        crosses = (y0[k] > y) != (y1[k] > y)
        xi = x0[k] + (y - y0[k]) * (x1[k] - x0[k]) / ((y1[k] - y0[k]) or 1e-12)
        inside ^= crosses & (x < xi)
    block[todo[0][inside], todo[1][inside]] = JUNCTION


def _disc(lab: np.ndarray, grid: Grid, centre: np.ndarray, radius: float, value: int) -> None:
    rows = grid.rows(centre[1] - radius, centre[1] + radius)
    cols = grid.cols(centre[0] - radius, centre[0] + radius)
    ys, xs = grid.centres(rows, cols)
    inside = np.hypot(xs - centre[0], ys - centre[1]) <= radius
    block = lab[rows, cols]
    block[inside] = value


def network_markings(paint: np.ndarray, layout, lanes, grid: Grid) -> None:
    """Dashed centre lines, stop lines and zebra crossings (where pedestrians cross)."""
    half = layout.lane_width / 2
    for (r, u), chain in lanes.chain_of.items():
        a, b = layout.roads[r]
        v = b if u == a else a
        total = sum(lanes.pieces[p].length for p in chain)
        offset = 0.0
        for p in chain:
            seg, length = piece_seg(lanes, p), lanes.pieces[p].length
            if u == a:  # the centre line once per road, from its first node's lane
                for d0 in np.arange(6.0, total - 6.0, 6.0):
                    lo, hi = max(d0 - offset, 0.0), min(d0 + 3.0 - offset, length)
                    stamp(paint, grid, seg, -half - 0.075, -half + 0.075, True, (lo, hi))
            offset += length
        last = piece_seg(lanes, chain[-1])
        end = last[3]
        if layout.degree(v) >= 3 or v in layout.roundabouts:
            stamp(paint, grid, last, -half, half, True, (end - 4.5, end - 4.1))
            for y in np.arange(-2 * half + 0.25, 2 * half - 0.25, 1.0):
                stamp(paint, grid, last, y - half, y - half + 0.5, True, (end - 3.5, end - 0.5))


class NetworkRoadMap(RoadMap):
    """``RoadMap`` of a network town: the stamped labels, and each node's junction area a disc of
    its ``reach``."""

    def __init__(self, layout, lanes, res: float = MAP_RESOLUTION) -> None:
        self.layout = layout
        self.grid = Grid.around(layout, res)
        self.labels = network_labels(layout, lanes, self.grid)
        self.node_xy = layout.nodes
        self.node_degree = np.array([layout.degree(n) for n in range(len(layout.nodes))])
        ids = np.full(self.labels.shape, -1, dtype=np.int16)
        for n, (x, y) in enumerate(layout.nodes):
            _disc(ids, self.grid, np.array([x, y]), layout.reach[n], n)
        self.node_ids = ids


def _side_points(lanes, chain: list[int], s_values) -> list[np.ndarray]:
    """Points on the sidewalk centre line right of a lane chain at chain distances ``s_values``."""
    return _lateral_points(lanes, chain, s_values, WALK_FROM_LANE)


class NetworkWalkGraph(WalkGraph):
    """Sidewalks right of every lane chain, round every corner, across every arm of a junction."""

    def __init__(self, layout, lanes) -> None:
        self._lanes = lanes
        super().__init__(layout)

    def _segments(self, layout):
        lanes = self._lanes
        for chain in lanes.chain_of.values():
            total = sum(lanes.pieces[p].length for p in chain)
            n = max(2, math.ceil((total - 2 * CROSSWALK_FROM_END) / 3.0) + 1)
            pts = _side_points(lanes, chain, np.linspace(CROSSWALK_FROM_END, total - CROSSWALK_FROM_END, n))
            yield from ((pts[i], pts[i + 1], False) for i in range(len(pts) - 1))
        for lane_in, conns, lane_out in corner_chains(layout, lanes):
            chain_in = _chain(lanes, lane_in)
            total = sum(lanes.pieces[p].length for p in chain_in)
            pts = _side_points(lanes, chain_in, [total - CROSSWALK_FROM_END, total])
            for c in conns:
                pts += list(sample_path(offset_path([piece_seg(lanes, c)], CONNECTOR_HALF + 1.5), 2.0)[1])
            pts += _side_points(lanes, _chain(lanes, lane_out), [0.0, CROSSWALK_FROM_END])
            yield from ((pts[i], pts[i + 1], False) for i in range(len(pts) - 1))
        for n in range(len(layout.nodes)):
            if layout.degree(n) < 3 and n not in layout.roundabouts:
                continue
            for r, _d in layout.arms(n):
                a, b = layout.roads[r]
                chain_in = lanes.chain_of[(r, b if a == n else a)]
                total = sum(lanes.pieces[p].length for p in chain_in)
                p_in = _side_points(lanes, chain_in, [total - CROSSWALK_FROM_END])[0]
                p_out = _side_points(lanes, lanes.chain_of[(r, n)], [CROSSWALK_FROM_END])[0]
                yield p_in, p_out, True


def _chain(lanes, piece: int) -> list[int]:
    p = lanes.pieces[piece]
    return lanes.chain_of[(p.road, p.from_node)]


def network_walk(layout, lanes) -> NetworkWalkGraph:
    return NetworkWalkGraph(layout, lanes)


def network_decor(layout, roadmap: RoadMap) -> Decor:
    """Trees and poles on the sidewalks, buildings behind them; placed from ``layout.decor.seed``."""
    from sncm.simulator.network_lanes import NetworkLaneGraph

    lanes = NetworkLaneGraph(layout)
    dec, rng = layout.decor, np.random.default_rng(layout.decor.seed)
    half, front = (
        layout.lane_width / 2,
        layout.lane_width / 2 + layout.sidewalk_width + layout.decor.building_setback,
    )
    trees, poles, blds = [], [], []
    for chain in lanes.chain_of.values():
        total = sum(lanes.pieces[p].length for p in chain)
        clear = CROSSWALK_FROM_END + 4.0
        for spacing, lateral, out in (
            (dec.tree_spacing, half + 0.8, trees),
            (dec.pole_spacing, half + 0.35, poles),
        ):
            s = np.arange(clear, total - clear, spacing) + rng.uniform(-0.25, 0.25) * spacing
            for q in _lateral_points(lanes, chain, s[(s > clear) & (s < total - clear)], lateral):
                if roadmap.label_at(np.array([q[0]]), np.array([q[1]]))[0] == SIDEWALK:
                    out.append(q)
        s = front + BUILDING_DEPTH[1]
        while dec.buildings:
            width, depth = rng.uniform(*BUILDING_WIDTH), rng.uniform(*BUILDING_DEPTH)
            if s + width > total - front - BUILDING_DEPTH[1]:
                break
            corners = _lateral_points(lanes, chain, [s, s + width], front) + _lateral_points(
                lanes, chain, [s, s + width], front + depth
            )
            box = np.concatenate([np.min(corners, axis=0), np.max(corners, axis=0)])
            if _free(box, roadmap, blds):
                blds.append(
                    (box, rng.uniform(*dec.building_height), int(rng.integers(len(dec.building_palette))))
                )
            s += width + rng.uniform(*BUILDING_GAP)
    trees = np.array(trees).reshape(-1, 2) if dec.trees else np.zeros((0, 2))
    poles = np.array(poles).reshape(-1, 2) if dec.poles else np.zeros((0, 2))
    palette = np.array(dec.building_palette, dtype=np.uint8)
    return Decor(
        trees=trees,
        tree_height=rng.uniform(*TREE_HEIGHT, len(trees)),
        poles=poles,
        buildings=np.array([b for b, _, _ in blds]).reshape(-1, 4),
        building_height=np.array([h for _, h, _ in blds]),
        building_colour=palette[[c for _, _, c in blds]].reshape(-1, 3),
    )


def _lateral_points(lanes, chain: list[int], s_values, lateral: float) -> list[np.ndarray]:
    """Points ``lateral`` m right of a lane chain's centre line at chain distances ``s_values``."""
    out = []
    for s in s_values:
        for p in chain:
            length = lanes.pieces[p].length
            if s <= length + 1e-9 or p == chain[-1]:
                x, y, h = seg_pose(piece_seg(lanes, p), min(s, length))
                out.append(np.array([float(x) + lateral * math.sin(h), float(y) - lateral * math.cos(h)]))
                break
            s -= length
    return out
