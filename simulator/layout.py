"""Town layouts: the road network as data (``towns/*.json``), loaded and checked.

A layout is a set of named nodes (junction centres, in metres, x east and y north) and straight,
axis-aligned two-lane roads between them. A node where two perpendicular roads meet is a corner (a
bend, no choice of exit); three roads make a T junction and four an X junction. Dead ends and
collinear two-road nodes are refused: the first would need U-turns, the second is one road.
A file with ``"kind": "network"`` (curved roads, junctions at any angle, roundabouts) is read by
``sncm.simulator.network`` instead.

Everything derived from a layout (lanes, the surface map, roadside objects) lives elsewhere; this
module only reads and validates, so a bad file fails here with a message that names the file and
the offending node or road.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from sncm.errors import InvalidInputError

LANE_WIDTH = 3.5  # [m] default width of one lane
SIDEWALK_WIDTH = 3.0  # [m]
CURB_RADIUS = 6.0  # [m] radius of the rounded inner kerb at a junction corner
MIN_LANE_LENGTH = 20.0  # [m] straight lane left between two junction areas
TOWN_PACKAGE = "sncm.simulator"
TOWN_DIR = "towns"


class LayoutError(InvalidInputError):
    """A town layout file is malformed: bad JSON, geometry or connectivity."""


@dataclass(frozen=True)
class Decor:
    """How roadside objects are scattered (all positions follow from ``seed``)."""

    seed: int = 0
    tree_spacing: float = 15.0  # [m] mean gap between trees along a sidewalk
    pole_spacing: float = 30.0  # [m] gap between lamp poles
    building_setback: float = 3.0  # [m] from the outer edge of the sidewalk
    building_height: tuple[float, float] = (6.0, 18.0)  # [m] range
    building_palette: tuple[tuple[int, int, int], ...] = ((150, 120, 100), (170, 165, 150), (120, 110, 120))
    trees: bool = True
    poles: bool = True
    buildings: bool = True

    def __post_init__(self) -> None:
        if self.tree_spacing <= 2 or self.pole_spacing <= 2:
            raise LayoutError(f"decor spacings must be > 2 m, got {self.tree_spacing}, {self.pole_spacing}")
        lo, hi = self.building_height
        if not 2.0 <= lo <= hi:
            raise LayoutError(f"decor.building_height must be 2 <= low <= high, got {self.building_height}")
        if not self.building_palette:
            raise LayoutError("decor.building_palette must hold at least one colour")


@dataclass(frozen=True)
class Layout:
    """A validated road network. Node and road indices are positions in ``nodes`` / ``roads``."""

    name: str
    node_names: tuple[str, ...]
    nodes: np.ndarray  # (N, 2) [m]
    roads: tuple[tuple[int, int], ...]  # node index pairs
    lane_width: float = LANE_WIDTH
    sidewalk_width: float = SIDEWALK_WIDTH
    curb_radius: float = CURB_RADIUS
    description: str = ""
    decor: Decor = field(default_factory=Decor)

    @property
    def half_road(self) -> float:
        """Half the road width [m]: one lane either side of the centre line."""
        return self.lane_width

    @property
    def junction_reach(self) -> float:
        """Distance [m] from a node centre to where its junction area ends along each road."""
        return self.half_road + self.curb_radius

    def arms(self, node: int) -> list[tuple[int, np.ndarray]]:
        """(road index, unit direction from the node along that road) for each road at ``node``."""
        out = []
        for r, (a, b) in enumerate(self.roads):
            if node in (a, b):
                other = b if a == node else a
                d = self.nodes[other] - self.nodes[node]
                out.append((r, d / np.linalg.norm(d)))
        return out

    def degree(self, node: int) -> int:
        return sum(node in road for road in self.roads)

    def road_length(self, road: int) -> float:
        """Centre-line length [m] of a road, node to node."""
        a, b = self.roads[road]
        return float(np.linalg.norm(self.nodes[b] - self.nodes[a]))

    def node_kind(self, node: int) -> str:
        """``corner``, ``T`` or ``X`` (network towns add ``Y``, ``5-way`` and ``roundabout``)."""
        return {2: "corner", 3: "T", 4: "X"}[self.degree(node)]

    def bounds(self, margin: float = 0.0) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) [m] of the node centres, widened by ``margin``."""
        lo = self.nodes.min(axis=0) - margin
        hi = self.nodes.max(axis=0) + margin
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _fail(where: str, message: str) -> LayoutError:
    return LayoutError(message, where=where)


def _positive(raw: dict, key: str, default: float, where: str) -> float:
    value = raw.get(key, default)
    if not isinstance(value, int | float) or isinstance(value, bool) or not value > 0:
        raise _fail(where, f"{key} must be a positive number of metres, got {value!r}")
    return float(value)


def _parse_nodes(raw: object, where: str) -> tuple[tuple[str, ...], np.ndarray]:
    if not isinstance(raw, dict) or len(raw) < 4:
        raise _fail(where, "nodes must be an object of at least 4 named [x, y] positions")
    names, xy = [], []
    for name, pos in raw.items():
        ok = isinstance(pos, list | tuple) and len(pos) == 2
        if not ok or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in pos):
            raise _fail(f"{where}: node {name!r}", f"position must be [x, y] in metres, got {pos!r}")
        names.append(str(name))
        xy.append((float(pos[0]), float(pos[1])))
    return tuple(names), np.asarray(xy, dtype=np.float64)


def _parse_roads(raw: object, names: tuple[str, ...], where: str) -> tuple[tuple[int, int], ...]:
    if not isinstance(raw, list) or not raw:
        raise _fail(where, "roads must be a non-empty list of [node, node] pairs")
    index = {n: i for i, n in enumerate(names)}
    roads: list[tuple[int, int]] = []
    for k, pair in enumerate(raw):
        at = f"{where}: road {k} {pair!r}"
        if not isinstance(pair, list | tuple) or len(pair) != 2:
            raise _fail(at, "a road is a [node, node] pair")
        a, b = (index.get(str(p)) for p in pair)
        if a is None or b is None:
            raise _fail(at, f"names a node that is not in nodes (known: {', '.join(names)})")
        if a == b:
            raise _fail(at, "joins a node to itself")
        if (a, b) in roads or (b, a) in roads:
            raise _fail(at, "is listed twice")
        roads.append((a, b))
    return tuple(roads)


def _check_geometry(layout: Layout, where: str) -> None:
    p = layout.nodes
    reach = layout.junction_reach
    for k, (a, b) in enumerate(layout.roads):
        at = f"{where}: road {layout.node_names[a]}-{layout.node_names[b]}"
        d = p[b] - p[a]
        if abs(d[0]) > 1e-9 and abs(d[1]) > 1e-9:
            raise _fail(
                at,
                f"is not axis-aligned (dx={d[0]:.2f} m, dy={d[1]:.2f} m); roads run east-west or north-south",
            )
        length = float(np.abs(d).sum())
        if length < 2 * reach + MIN_LANE_LENGTH:
            raise _fail(
                at, f"is {length:.1f} m long; it must be at least {2 * reach + MIN_LANE_LENGTH:.1f} m"
            )
        for n in range(len(p)):
            if n not in (a, b) and _on_segment(p[n], p[a], p[b]):
                raise _fail(at, f"passes through node {layout.node_names[n]}; split it there")
        for j in range(k + 1, len(layout.roads)):
            c, e = layout.roads[j]
            if len({a, b, c, e}) == 4 and _segments_cross(p[a], p[b], p[c], p[e]):
                other = f"{layout.node_names[c]}-{layout.node_names[e]}"
                raise _fail(at, f"crosses road {other} away from a node; add a junction node")


def _check_nodes(layout: Layout, where: str) -> None:
    for n, name in enumerate(layout.node_names):
        at = f"{where}: node {name!r}"
        arms = layout.arms(n)
        dirs = [tuple(np.round(d).astype(int)) for _, d in arms]
        if len(arms) == 0:
            raise _fail(at, "has no road")
        if len(arms) == 1:
            raise _fail(
                at, "is a dead end (one road); dead ends need U-turns, which the simulator does not model"
            )
        if len(set(dirs)) != len(dirs):
            raise _fail(at, "has two roads leaving in the same direction")
        if len(arms) == 2 and dirs[0] == tuple(-np.asarray(dirs[1])):
            raise _fail(at, "joins two collinear roads; merge them into one road")


def _check_connected(layout: Layout, where: str) -> None:
    seen, todo = {0}, [0]
    while todo:
        n = todo.pop()
        for a, b in layout.roads:
            for u, v in ((a, b), (b, a)):
                if u == n and v not in seen:
                    seen.add(v)
                    todo.append(v)
    if len(seen) != len(layout.nodes):
        missing = [layout.node_names[i] for i in range(len(layout.nodes)) if i not in seen]
        raise _fail(where, f"the road network is not connected; unreachable nodes: {', '.join(missing)}")


def _on_segment(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    lo, hi = np.minimum(a, b) - 1e-9, np.maximum(a, b) + 1e-9
    return bool(np.all(q >= lo) and np.all(q <= hi))


def _segments_cross(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> bool:
    # Axis-aligned segments: they meet iff their bounding boxes overlap.
    lo1, hi1 = np.minimum(a, b), np.maximum(a, b)
    lo2, hi2 = np.minimum(c, d), np.maximum(c, d)
    return bool(np.all(lo1 <= hi2 + 1e-9) and np.all(lo2 <= hi1 + 1e-9))


def _parse_decor(raw: object, where: str) -> Decor:
    if raw is None:
        return Decor()
    if not isinstance(raw, dict):
        raise _fail(where, "decor must be an object")
    known = {
        "seed",
        "tree_spacing_m",
        "pole_spacing_m",
        "building_setback_m",
        "building_height_m",
        "building_palette",
        "trees",
        "poles",
        "buildings",
    }
    unknown = set(raw) - known
    if unknown:
        raise _fail(where, f"decor has unknown keys {sorted(unknown)}; known: {sorted(known)}")
    d = Decor()
    try:
        return Decor(
            seed=int(raw.get("seed", d.seed)),
            tree_spacing=float(raw.get("tree_spacing_m", d.tree_spacing)),
            pole_spacing=float(raw.get("pole_spacing_m", d.pole_spacing)),
            building_setback=float(raw.get("building_setback_m", d.building_setback)),
            building_height=tuple(float(v) for v in raw.get("building_height_m", d.building_height)),
            building_palette=tuple(
                tuple(int(c) for c in rgb) for rgb in raw.get("building_palette", d.building_palette)
            ),
            trees=bool(raw.get("trees", True)),
            poles=bool(raw.get("poles", True)),
            buildings=bool(raw.get("buildings", True)),
        )
    except (TypeError, ValueError) as exc:
        raise _fail(where, f"decor: {exc}") from None


def layout_from_dict(raw: object, where: str = "layout") -> Layout:
    """Build and validate a ``Layout`` from the JSON object of a town file."""
    if not isinstance(raw, dict):
        raise _fail(where, "a town file holds one JSON object")
    if raw.get("kind") == "network":  # roads beyond the grid (sncm.simulator.network)
        from sncm.simulator.network import network_from_dict

        return network_from_dict(raw, where)
    name = raw.get("name")
    if not isinstance(name, str) or not name:
        raise _fail(where, "name must be a non-empty string")
    names, nodes = _parse_nodes(raw.get("nodes"), where)
    layout = Layout(
        name=name,
        node_names=names,
        nodes=nodes,
        roads=_parse_roads(raw.get("roads"), names, where),
        lane_width=_positive(raw, "lane_width_m", LANE_WIDTH, where),
        sidewalk_width=_positive(raw, "sidewalk_width_m", SIDEWALK_WIDTH, where),
        curb_radius=_positive(raw, "curb_radius_m", CURB_RADIUS, where),
        description=str(raw.get("description", "")),
        decor=_parse_decor(raw.get("decor"), where),
    )
    if layout.curb_radius <= layout.sidewalk_width:
        raise _fail(
            where,
            f"curb_radius_m ({layout.curb_radius}) must exceed sidewalk_width_m ({layout.sidewalk_width})",
        )
    _check_geometry(layout, where)
    _check_nodes(layout, where)
    _check_connected(layout, where)
    return layout


def available_towns() -> list[str]:
    """Names of the towns shipped in ``simulator/towns/`` (``curves01``, ``curves02``, ``town01``, ``town02``)."""
    folder = resources.files(TOWN_PACKAGE).joinpath(TOWN_DIR)
    return sorted(p.name[: -len(".json")] for p in folder.iterdir() if p.name.endswith(".json"))


def load_layout(town: str | Path) -> Layout:
    """Load a layout by shipped name (``"town01"``) or from a path to a JSON file."""
    path = Path(town)
    if path.suffix == ".json" or path.exists():
        where = str(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise _fail(where, f"cannot read town file: {exc.strerror}") from None
    else:
        names = available_towns()
        if str(town) not in names:
            raise LayoutError(f"unknown town {town!r}; shipped towns: {', '.join(names)}")
        where = f"towns/{town}.json"
        text = resources.files(TOWN_PACKAGE).joinpath(TOWN_DIR, f"{town}.json").read_text()
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise _fail(where, f"invalid JSON at line {exc.lineno}: {exc.msg}") from None
    return layout_from_dict(raw, where)
