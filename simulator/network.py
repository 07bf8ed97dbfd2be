"""Towns beyond the grid ("kind": "network"): roads as polylines with rounded vertices, junctions
where roads meet at any angle, and roundabouts.

A road runs from one node to another through optional ``via`` points; each interior vertex is
rounded by a circular arc (``radius``), so a road's centre line is a chain of straight and
constant-curvature pieces and a road with one vertex and a large radius is mostly one arc. Every
road leaves and enters its nodes straight for at least the node's junction area plus
``MIN_END_STRAIGHT``. One lane each way, right-hand traffic, as in the grid towns.

A node where three or more roads meet is a junction; its size (``reach``: how far from its centre
the lanes end) follows from the angles between its arms, so that kerbs do not overlap and every
connector (one circular arc from each incoming lane to each outgoing lane of another arm) has a
radius of at least ``MIN_TURN_RADIUS``. A node listed under ``roundabouts`` is a one-lane,
counter-clockwise ring: each arm joins it by an entry arc and leaves it by an exit arc.

Commands follow CARLA's planner rule on the angle between the entry lane's direction and the exit
lane's direction (``turn_of_angle``); a roundabout passage is one junction passage from the arm the
car came in by to the arm it leaves by. This module reads and checks; ``network_lanes`` builds the
lane graph and ``network_surface`` the ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sncm.simulator.layout import (
    CURB_RADIUS,
    LANE_WIDTH,
    SIDEWALK_WIDTH,
    Layout,
    LayoutError,
    _check_connected,
    _fail,
    _parse_decor,
    _parse_nodes,
    _positive,
)

NETWORK_KIND = "network"
MIN_END_STRAIGHT = 15.0  # [m] of straight lane beyond each junction area
MIN_TURN_RADIUS = 7.5  # [m] of every junction connector (the van's tightest circle is ~6 m)
MIN_ARM_ANGLE = 30.0  # [deg] between two arms of one node
STRAIGHT_THRESHOLD = 35.0  # [deg] CARLA's planner: a turn under this is "straight"
DEFAULT_BEND_RADIUS = 25.0  # [m] of the arc rounding a via point
RING_ENTRY_RADIUS = 10.0  # [m] of a roundabout's entry and exit arcs
RING_WIDTH = 6.0  # [m] of a roundabout's tarmac ring (one lane and aprons)

Seg = tuple[float, float, float, float, float]  # x0, y0, heading0, length, curvature


def turn_of_angle(angle_deg: float) -> str:
    """CARLA's rule: the signed change of heading [deg] (> 0 = to the left) from the entry lane to
    the exit lane; under ``STRAIGHT_THRESHOLD`` in size it is ``straight``, else ``left`` or
    ``right`` by its sign (``agents/navigation``: the local planner's 35-degree threshold and the
    global route planner's sign of the cross product)."""
    if abs(angle_deg) < STRAIGHT_THRESHOLD:
        return "straight"
    return "left" if angle_deg > 0 else "right"


def signed_angle(h_from: float, h_to: float) -> float:
    """Heading change [deg] in (-180, 180] from ``h_from`` to ``h_to`` [rad] (> 0 = to the left)."""
    d = math.degrees(math.remainder(h_to - h_from, 2 * math.pi))
    return 180.0 if d <= -180.0 else d


def seg_pose(seg: Seg, s: np.ndarray | float):
    """(x, y, heading) at ``s`` [m] along a constant-curvature segment."""
    x0, y0, h0, _length, k = seg
    s = np.asarray(s, dtype=np.float64)
    h = h0 + k * s
    if abs(k) < 1e-12:
        return x0 + s * math.cos(h0), y0 + s * math.sin(h0), h
    return x0 + (np.sin(h) - math.sin(h0)) / k, y0 + (math.cos(h0) - np.cos(h)) / k, h


def seg_end(seg: Seg) -> tuple[float, float, float]:
    x, y, h = seg_pose(seg, seg[3])
    return float(x), float(y), float(h)


def fillet_path(points: np.ndarray, radius: float, where: str) -> list[Seg]:
    """The centre line through ``points`` (K, 2) with every interior vertex rounded by an arc."""
    segs: list[Seg] = []
    cur = points[0].astype(np.float64)
    for i in range(1, len(points)):
        d_in = points[i] - points[i - 1]
        u_in = d_in / np.linalg.norm(d_in)
        if i == len(points) - 1:
            end = points[i]
            length = float(np.linalg.norm(end - cur))
            segs.append((float(cur[0]), float(cur[1]), math.atan2(u_in[1], u_in[0]), length, 0.0))
            break
        d_out = points[i + 1] - points[i]
        u_out = d_out / np.linalg.norm(d_out)
        turn = math.atan2(u_in[0] * u_out[1] - u_in[1] * u_out[0], float(u_in @ u_out))
        t = radius * math.tan(abs(turn) / 2)
        a = points[i] - t * u_in
        straight = float((a - cur) @ u_in)
        if straight < -1e-6 or t > np.linalg.norm(d_out) + 1e-6:
            raise _fail(where, f"via point {points[i].tolist()} cannot be rounded with radius {radius} m")
        h = math.atan2(u_in[1], u_in[0])
        segs.append((float(cur[0]), float(cur[1]), h, max(straight, 0.0), 0.0))
        if abs(turn) > 1e-9:
            segs.append((float(a[0]), float(a[1]), h, radius * abs(turn), math.copysign(1.0 / radius, turn)))
        cur = points[i] + t * u_out
    return [s for s in segs if s[3] > 1e-9]


def reverse_path(segs: list[Seg]) -> list[Seg]:
    out = []
    for seg in reversed(segs):
        x, y, h = seg_end(seg)
        out.append((x, y, h + math.pi, seg[3], -seg[4]))
    return out


def offset_path(segs: list[Seg], off: float) -> list[Seg]:
    """The path ``off`` metres to the right of ``segs`` (same headings, scaled curvatures)."""
    out = []
    for x0, y0, h0, length, k in segs:
        scale = 1.0 + k * off
        out.append((x0 + off * math.sin(h0), y0 - off * math.cos(h0), h0, length * scale, k / scale))
    return out


def trim_path(segs: list[Seg], head: float, tail: float) -> list[Seg]:
    """``segs`` without its first ``head`` and last ``tail`` metres (both ends must be straight)."""
    out = list(segs)
    x0, y0, h0, length, k = out[0]
    out[0] = (x0 + head * math.cos(h0), y0 + head * math.sin(h0), h0, length - head, k)
    x0, y0, h0, length, k = out[-1]
    out[-1] = (x0, y0, h0, length - tail, k)
    return [s for s in out if s[3] > 1e-9]


def path_length(segs: list[Seg]) -> float:
    return float(sum(s[3] for s in segs))


def sample_path(segs: list[Seg], step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s (N,), xy (N, 2), heading (N,)) every ~``step`` m along a path, both ends included."""
    ss, xy, hh, offset = [], [], [], 0.0
    for seg in segs:
        n = max(2, int(math.ceil(seg[3] / step)) + 1)
        s = np.linspace(0.0, seg[3], n)
        x, y, h = seg_pose(seg, s)
        ss.append(offset + s)
        xy.append(np.stack([np.broadcast_to(x, s.shape), np.broadcast_to(y, s.shape)], axis=1))
        hh.append(np.broadcast_to(h, s.shape))
        offset += seg[3]
    return np.concatenate(ss), np.concatenate(xy), np.concatenate(hh)


def right_vec(h: float) -> np.ndarray:
    return np.array([math.sin(h), -math.cos(h)])


def connector_arc(c: np.ndarray, a_in: np.ndarray, a_out: np.ndarray, reach: float, off: float) -> Seg:
    """The symmetric arc from the lane arriving along arm ``a_in`` to the lane leaving along
    ``a_out`` (unit directions from the node centre ``c``), both ending ``reach`` m from ``c``."""
    h0 = math.atan2(-a_in[1], -a_in[0])
    h1 = math.atan2(a_out[1], a_out[0])
    p0 = c + reach * a_in + off * right_vec(h0)
    p1 = c + reach * a_out + off * right_vec(h1)
    turn = math.remainder(h1 - h0, 2 * math.pi)
    chord = float(np.linalg.norm(p1 - p0))
    if abs(turn) < 1e-9:
        return (float(p0[0]), float(p0[1]), h0, chord, 0.0)
    r = chord / (2 * math.sin(abs(turn) / 2))
    return (float(p0[0]), float(p0[1]), h0, r * abs(turn), math.copysign(1.0 / r, turn))


def junction_reach(c: np.ndarray, arms: list[np.ndarray], half: float, side: float, off: float) -> float:
    """How far from the node centre the lanes end: kerbs of neighbouring arms clear, and every
    connector's radius at least ``MIN_TURN_RADIUS``."""
    ang = sorted(math.atan2(a[1], a[0]) for a in arms)
    gaps = [(ang[(i + 1) % len(ang)] - ang[i]) % (2 * math.pi) or 2 * math.pi for i in range(len(ang))]
    reach = max(half + CURB_RADIUS, side / math.tan(min(min(gaps), math.pi * 0.999) / 2) + 0.5)
    for _ in range(400):
        radii = [
            abs(1.0 / k)
            for i, a in enumerate(arms)
            for j, b in enumerate(arms)
            if i != j and abs(k := connector_arc(c, a, b, reach, off)[4]) > 1e-12
        ]
        if not radii or min(radii) >= MIN_TURN_RADIUS:
            return reach
        reach += 0.25
    return reach


@dataclass(frozen=True)
class Roundabout:
    """A ring of one lane, counter-clockwise, ``radius`` [m] at its centre line, and the angles [rad]
    where each arm's entry arc joins it and its exit arc leaves it (``entry_angle`` either side)."""

    radius: float
    entry_radius: float
    entry_angle: float  # [rad] from the arm's axis to where its arcs meet the ring
    reach: float  # [m] from the centre to where the arms' lanes end


def roundabout_geometry(radius: float, off: float, entry_radius: float = RING_ENTRY_RADIUS) -> Roundabout:
    """Entry arc of radius ``entry_radius`` tangent to the incoming lane and to the ring outside."""
    sin_t = (off + entry_radius) / (radius + entry_radius)
    theta = math.asin(sin_t)
    return Roundabout(radius, entry_radius, theta, (radius + entry_radius) * math.cos(theta))


@dataclass(frozen=True)
class NetworkLayout(Layout):
    """A ``Layout`` whose roads are paths (``paths[r]``: centre line from ``roads[r][0]`` to
    ``roads[r][1]``), with a junction size per node and the roundabouts by node index."""

    paths: tuple = ()
    reach: tuple[float, ...] = ()
    roundabouts: dict = None  # node -> Roundabout

    def arms(self, node: int) -> list[tuple[int, np.ndarray]]:
        out = []
        for r, (a, b) in enumerate(self.roads):
            if node == a:
                h = self.paths[r][0][2]
                out.append((r, np.array([math.cos(h), math.sin(h)])))
            elif node == b:
                h = seg_end(self.paths[r][-1])[2] + math.pi
                out.append((r, np.array([math.cos(h), math.sin(h)])))
        return out

    def road_length(self, road: int) -> float:
        """Centre-line length [m] of a road, node to node."""
        return path_length(self.paths[road])

    def node_kind(self, node: int) -> str:
        if node in self.roundabouts:
            return "roundabout"
        deg = self.degree(node)
        if deg == 2:
            return "corner"
        if deg == 3:
            arms = [d for _, d in self.arms(node)]
            straight = any(
                float(a @ b) < -math.cos(math.radians(STRAIGHT_THRESHOLD)) for a in arms for b in arms
            )
            return "T" if straight else "Y"
        return "X" if deg == 4 else f"{deg}-way"

    def bounds(self, margin: float = 0.0) -> tuple[float, float, float, float]:
        pts = np.concatenate([self.nodes] + [sample_path(list(p), 5.0)[1] for p in self.paths])
        lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _parse_road(raw: object, index: dict, nodes: np.ndarray, where: str):
    if isinstance(raw, list | tuple) and len(raw) == 2:
        raw = {"from": raw[0], "to": raw[1]}
    if not isinstance(raw, dict) or not {"from", "to"} <= set(raw):
        raise _fail(where, "a road is [node, node] or {from, to, via?, radius?}")
    unknown = set(raw) - {"from", "to", "via", "radius"}
    if unknown:
        raise _fail(where, f"unknown keys {sorted(unknown)}")
    a, b = index.get(str(raw["from"])), index.get(str(raw["to"]))
    if a is None or b is None or a == b:
        raise _fail(where, "from/to must name two different nodes of nodes")
    via = raw.get("via", [])
    try:
        pts = np.array([nodes[a], *[[float(v[0]), float(v[1])] for v in via], nodes[b]], dtype=np.float64)
    except (TypeError, ValueError, IndexError):
        raise _fail(where, f"via must be a list of [x, y] points, got {via!r}") from None
    if np.any(np.linalg.norm(np.diff(pts, axis=0), axis=1) < 1.0):
        raise _fail(where, "two consecutive points of the road coincide")
    radius = _positive(raw, "radius", DEFAULT_BEND_RADIUS, where)
    return (a, b), fillet_path(pts, radius, where)


def _parse_roundabouts(raw: object, index: dict, off: float, where: str) -> dict:
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise _fail(where, "roundabouts must be an object {node: {radius}}")
    out = {}
    for name, spec in raw.items():
        at = f"{where}: roundabout {name!r}"
        if name not in index or not isinstance(spec, dict) or set(spec) - {"radius"}:
            raise _fail(at, "must name a node and hold only radius (of the ring's centre line, m)")
        radius = _positive(spec, "radius", 14.0, at)
        if radius < 10.0:
            raise _fail(at, f"radius {radius} m is under 10 m")
        out[index[name]] = roundabout_geometry(radius, off)
    return out


def _node_reach(lay: NetworkLayout, n: int, where: str) -> float:
    at = f"{where}: node {lay.node_names[n]!r}"
    arms = [d for _, d in lay.arms(n)]
    if len(arms) < 2:
        raise _fail(
            at, "is a dead end (one road); dead ends need U-turns, which the simulator does not model"
        )
    ang = sorted(math.degrees(math.atan2(a[1], a[0])) for a in arms)
    gaps = [(ang[(i + 1) % len(ang)] - ang[i]) % 360.0 for i in range(len(ang))]
    if min(gaps) < MIN_ARM_ANGLE - 1e-6:
        raise _fail(at, f"has two roads only {min(gaps):.1f} deg apart; at least {MIN_ARM_ANGLE:.0f} deg")
    ring = lay.roundabouts.get(n)
    if ring is not None:
        need = 2 * math.degrees(ring.entry_angle) + 5.0
        if len(arms) < 3 or min(gaps) < need:
            raise _fail(at, f"a roundabout needs 3 or more arms at least {need:.0f} deg apart")
        return ring.reach
    if len(arms) == 2 and abs(gaps[0] - 180.0) < 10.0:
        raise _fail(at, "joins two nearly collinear roads; make it one road (with a via point)")
    side = lay.half_road + lay.sidewalk_width
    return junction_reach(lay.nodes[n], arms, lay.half_road, side, lay.lane_width / 2)


def _check_network(lay: NetworkLayout, where: str) -> None:
    """Road ends straight beyond the junction areas; roads apart from each other away from nodes."""
    samples = []
    for r, (a, b) in enumerate(lay.roads):
        at = f"{where}: road {lay.node_names[a]}-{lay.node_names[b]}"
        path = lay.paths[r]
        for seg, node in ((path[0], a), (path[-1], b)):
            need = lay.reach[node] + MIN_END_STRAIGHT
            if abs(seg[4]) > 0 or seg[3] < need:
                raise _fail(
                    at,
                    f"must run straight for {need:.1f} m at node {lay.node_names[node]} "
                    f"(its junction area reaches {lay.reach[node]:.1f} m); move or round its via points",
                )
        s, xy, _ = sample_path(path, 2.0)
        keep = (s > lay.reach[a] + 2.0) & (s < path_length(path) - lay.reach[b] - 2.0)
        samples.append(xy[keep])
    clear = 2 * (lay.half_road + lay.sidewalk_width)
    for i in range(len(samples)):
        for j in range(i + 1, len(samples)):
            d = np.linalg.norm(samples[i][:, None, :] - samples[j][None, :, :], axis=2)
            if d.size and d.min() < clear:
                ni, nj = lay.roads[i], lay.roads[j]
                raise _fail(
                    where,
                    f"roads {lay.node_names[ni[0]]}-{lay.node_names[ni[1]]} and "
                    f"{lay.node_names[nj[0]]}-{lay.node_names[nj[1]]} come within {d.min():.1f} m "
                    f"(at least {clear:.0f} m) away from a node; cross them at a junction node",
                )


NETWORK_KEYS = {
    "name",
    "kind",
    "description",
    "nodes",
    "roads",
    "roundabouts",
    "lane_width_m",
    "sidewalk_width_m",
    "curb_radius_m",
    "decor",
}


def network_from_dict(raw: dict, where: str) -> NetworkLayout:
    """Build and validate a ``NetworkLayout`` from a town file's object (``"kind": "network"``)."""
    unknown = set(raw) - NETWORK_KEYS
    if unknown:
        raise _fail(where, f"unknown keys {sorted(unknown)}; known: {sorted(NETWORK_KEYS)}")
    name = raw.get("name")
    if not isinstance(name, str) or not name:
        raise _fail(where, "name must be a non-empty string")
    names, nodes = _parse_nodes(raw.get("nodes"), where)
    index = {n: i for i, n in enumerate(names)}
    roads_raw = raw.get("roads")
    if not isinstance(roads_raw, list) or not roads_raw:
        raise _fail(where, "roads must be a non-empty list")
    roads, paths = [], []
    for k, spec in enumerate(roads_raw):
        pair, path = _parse_road(spec, index, nodes, f"{where}: road {k}")
        if pair in roads or pair[::-1] in roads:
            raise _fail(f"{where}: road {k}", "joins two nodes already joined by another road")
        roads.append(pair)
        paths.append(tuple(path))
    lane_width = _positive(raw, "lane_width_m", LANE_WIDTH, where)
    base = dict(
        name=name,
        node_names=names,
        nodes=nodes,
        roads=tuple(roads),
        lane_width=lane_width,
        sidewalk_width=_positive(raw, "sidewalk_width_m", SIDEWALK_WIDTH, where),
        curb_radius=_positive(raw, "curb_radius_m", CURB_RADIUS, where),
        description=str(raw.get("description", "")),
        decor=_parse_decor(raw.get("decor"), where),
        paths=tuple(paths),
        roundabouts=_parse_roundabouts(raw.get("roundabouts"), index, lane_width / 2, where),
    )
    draft = NetworkLayout(**base)
    reach = tuple(_node_reach(draft, n, where) for n in range(len(nodes)))
    layout = NetworkLayout(**base, reach=reach)
    _check_network(layout, where)
    _check_connected(layout, where)
    return layout


__all__ = [
    "NETWORK_KIND",
    "LayoutError",
    "NetworkLayout",
    "Roundabout",
    "network_from_dict",
    "signed_angle",
    "turn_of_angle",
]
