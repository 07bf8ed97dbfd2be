"""The town's ground surface as a label raster: grass, sidewalk, junction tarmac, and lanes by
driving direction. The simulation core asks it whether a point is off the road or in the lane of
the opposite direction; the camera's texture is painted from the same labels at a finer scale.

Roads are axis-aligned, so almost everything is a rectangle written as an array slice; only the
rounded kerbs at junction corners need per-pixel arithmetic. Raster row ``i`` is
``y = y0 + (i + 0.5) * res`` and column ``j`` is ``x = x0 + (j + 0.5) * res`` (row 0 is south).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sncm.simulator.layout import Layout

GRASS, SIDEWALK, JUNCTION, LANE_E, LANE_W, LANE_N, LANE_S = range(7)
LANE_DIRECTION = {  # label -> unit travel direction
    LANE_E: (1.0, 0.0),
    LANE_W: (-1.0, 0.0),
    LANE_N: (0.0, 1.0),
    LANE_S: (0.0, -1.0),
}
LANE_DIR0, N_LANE_DIRECTIONS = 7, 32  # network towns: label LANE_DIR0 + k is a lane heading k * 360/32 deg
MAP_RESOLUTION = 0.25  # [m/px] of the map the core queries
MAP_MARGIN = 40.0  # [m] of grass around the outermost roads


def _lane_label(d: np.ndarray) -> int:
    if abs(d[0]) > 0.5:
        return LANE_E if d[0] > 0 else LANE_W
    return LANE_N if d[1] > 0 else LANE_S


@dataclass(frozen=True)
class Grid:
    """A raster frame: origin (x0, y0) [m] of the south-west corner, resolution [m/px], size."""

    x0: float
    y0: float
    res: float
    width: int
    height: int

    @classmethod
    def around(cls, layout: Layout, res: float, margin: float = MAP_MARGIN) -> Grid:
        x0, y0, x1, y1 = layout.bounds(margin)
        return cls(x0, y0, res, int(np.ceil((x1 - x0) / res)), int(np.ceil((y1 - y0) / res)))

    def cols(self, x_lo: float, x_hi: float) -> slice:
        """Columns whose centres lie in [x_lo, x_hi)."""
        a = int(np.clip(np.ceil((x_lo - self.x0) / self.res - 0.5), 0, self.width))
        b = int(np.clip(np.ceil((x_hi - self.x0) / self.res - 0.5), 0, self.width))
        return slice(a, b)

    def rows(self, y_lo: float, y_hi: float) -> slice:
        a = int(np.clip(np.ceil((y_lo - self.y0) / self.res - 0.5), 0, self.height))
        b = int(np.clip(np.ceil((y_hi - self.y0) / self.res - 0.5), 0, self.height))
        return slice(a, b)

    def centres(self, rows: slice, cols: slice) -> tuple[np.ndarray, np.ndarray]:
        """(y (R, 1), x (1, C)) [m] of the pixel centres in a block."""
        ys = self.y0 + (np.arange(rows.start, rows.stop) + 0.5) * self.res
        xs = self.x0 + (np.arange(cols.start, cols.stop) + 0.5) * self.res
        return ys[:, None], xs[None, :]


def _rect(grid: Grid, xa: float, xb: float, ya: float, yb: float) -> tuple[slice, slice]:
    return grid.rows(min(ya, yb), max(ya, yb)), grid.cols(min(xa, xb), max(xa, xb))


def _road_box(layout: Layout, road: int, lateral: tuple[float, float], along: tuple[float, float]):
    """Corners of the box ``lateral`` (right of a->b) x ``along`` (from node a) [m] of a road."""
    a, b = layout.roads[road]
    pa, pb = layout.nodes[a], layout.nodes[b]
    d = (pb - pa) / np.linalg.norm(pb - pa)
    right = np.array([d[1], -d[0]])
    p = pa + along[0] * d + lateral[0] * right
    q = pa + along[1] * d + lateral[1] * right
    return p[0], q[0], p[1], q[1]


def corner_fillets(layout: Layout) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """(node, kerb-circle centre, quadrant signs) for each rounded corner between two adjacent arms."""
    out = []
    off = layout.half_road + layout.curb_radius
    for n in range(len(layout.nodes)):
        dirs = [np.round(d) for _, d in layout.arms(n)]
        for i, di in enumerate(dirs):
            for dj in dirs[i + 1 :]:
                if abs(di @ dj) < 0.5:  # perpendicular neighbours share a corner
                    sign = di + dj
                    out.append((n, layout.nodes[n] + off * sign, sign))
    return out


def rasterize_labels(layout: Layout, grid: Grid) -> np.ndarray:
    """(height, width) uint8 labels of ``grid`` (see the module docstring for the codes)."""
    lab = np.full((grid.height, grid.width), GRASS, dtype=np.uint8)
    half, side, reach = layout.half_road, layout.half_road + layout.sidewalk_width, layout.junction_reach
    lengths = [float(np.linalg.norm(layout.nodes[b] - layout.nodes[a])) for a, b in layout.roads]
    for r, length in enumerate(lengths):  # sidewalks, running on past the node centres
        lab[_rect(grid, *_road_box(layout, r, (-side, side), (-side, length + side)))] = SIDEWALK
    for _n, centre, sign in corner_fillets(layout):
        _paint_fillet(lab, grid, layout, centre, sign)
    for r, length in enumerate(lengths):  # tarmac: lanes by direction, junction areas at both ends
        a, b = layout.roads[r]
        d = layout.nodes[b] - layout.nodes[a]
        d = d / np.linalg.norm(d)
        lab[_rect(grid, *_road_box(layout, r, (0.0, half), (-half, length + half)))] = _lane_label(d)
        lab[_rect(grid, *_road_box(layout, r, (-half, 0.0), (-half, length + half)))] = _lane_label(-d)
        for lo, hi in ((-half, reach), (length - reach, length + half)):
            lab[_rect(grid, *_road_box(layout, r, (-half, half), (lo, hi)))] = JUNCTION
    return lab


def _paint_fillet(lab: np.ndarray, grid: Grid, layout: Layout, centre: np.ndarray, sign: np.ndarray) -> None:
    rc, sw = layout.curb_radius, layout.sidewalk_width
    corner = centre - rc * sign  # the kerb corner the fillet rounds off
    rows, cols = _rect(grid, corner[0], centre[0], corner[1], centre[1])
    ys, xs = grid.centres(rows, cols)
    dist = np.hypot(xs - centre[0], ys - centre[1])
    block = np.where(dist > rc, JUNCTION, np.where(dist > rc - sw, SIDEWALK, GRASS)).astype(np.uint8)
    lab[rows, cols] = block


_DIRECTIONS = np.zeros((LANE_DIR0 + N_LANE_DIRECTIONS, 2))  # label -> travel direction (zero for non-lanes)
for _label, _d in LANE_DIRECTION.items():
    _DIRECTIONS[_label] = _d
_k = np.arange(N_LANE_DIRECTIONS) * (2 * np.pi / N_LANE_DIRECTIONS)
_DIRECTIONS[LANE_DIR0:] = np.stack([np.cos(_k), np.sin(_k)], axis=1)


class RoadMap:
    """The label raster at ``MAP_RESOLUTION`` with point lookups for the simulation core.

    Lookups clip to the raster's edge, which is grass for ``MAP_MARGIN`` metres around the roads."""

    def __init__(self, layout: Layout, res: float = MAP_RESOLUTION) -> None:
        self.layout = layout
        self.grid = Grid.around(layout, res)
        self.labels = rasterize_labels(layout, self.grid)
        self.node_xy = layout.nodes
        self.node_degree = np.array([layout.degree(n) for n in range(len(layout.nodes))])
        self.node_ids = self._node_raster()

    def _node_raster(self) -> np.ndarray:
        ids = np.full(self.labels.shape, -1, dtype=np.int16)
        reach = self.layout.junction_reach
        for n, (x, y) in enumerate(self.node_xy):
            ids[self.grid.rows(y - reach, y + reach), self.grid.cols(x - reach, x + reach)] = n
        return ids

    def _index(self, x, y):
        g = self.grid
        j = np.minimum(np.maximum(((np.asarray(x) - g.x0) / g.res).astype(np.int64), 0), g.width - 1)
        i = np.minimum(np.maximum(((np.asarray(y) - g.y0) / g.res).astype(np.int64), 0), g.height - 1)
        return i, j

    def label_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Labels at world points [m]."""
        i, j = self._index(x, y)
        return self.labels[i, j]

    def junction_at(self, x: float, y: float) -> int:
        """The node whose junction area (a square of half-side ``junction_reach``) holds the point, or -1."""
        g = self.grid
        j = min(max(int((x - g.x0) / g.res), 0), g.width - 1)
        i = min(max(int((y - g.y0) / g.res), 0), g.height - 1)
        return int(self.node_ids[i, j])

    def surface_fractions(self, x: np.ndarray, y: np.ndarray, heading: float) -> tuple[float, float]:
        """(opposite-lane, off-road) fractions of the sample points of a footprint.

        Off-road counts sidewalk and grass, as CARLA's ``intersection_offroad``. Opposite lane counts
        lane points whose direction is against ``heading`` [rad]; junction tarmac counts as neither.
        """
        lab = self.label_at(x, y)
        n = max(len(lab), 1)
        off = float(np.count_nonzero(lab <= SIDEWALK)) / n
        d = _DIRECTIONS[lab]
        against = d[:, 0] * np.cos(heading) + d[:, 1] * np.sin(heading) < -0.3
        return float(np.count_nonzero(against)) / n, off
