"""The town painted once as a top-down texture the camera samples: grass, sidewalk tiles, kerbs,
asphalt, centre lines, stop lines and zebra crossings; with mip levels so distant ground is
averaged instead of aliased, and one baked copy per weather (light, wet road, puddles).

Level 0 is ``TEXEL`` m/px on the grid of ``roadmap.Grid``; level k is 2^k times coarser. All levels
live in one flat (M, 3) uint8 ``atlas`` so the camera gathers every ground pixel in one indexing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sncm.simulator.layout import Layout
from sncm.simulator.pedestrians import CROSSWALK_START, CROSSWALK_WIDTH
from sncm.simulator.roadmap import JUNCTION, SIDEWALK, Grid, _rect, _road_box, rasterize_labels
from sncm.simulator.weather import Weather

TEXEL = 0.125  # [m/px] at level 0
MIP_LEVELS = 5
TEXTURE_MARGIN = 30.0  # [m] of grass around the roads; beyond, the edge texels repeat
LINE_WIDTH = 0.15  # [m] painted lines
DASH = (3.0, 3.0)  # [m] centre-line dash and gap
STOP_LINE_WIDTH = 0.4  # [m]
ZEBRA = (0.5, 0.5)  # [m] stripe and gap across the road

# Surface kinds of the painted texture: base colour, blotch and grain amplitudes (grey levels).
SURFACES = (  # (name, rgb, blotches, grain)
    ("grass", (86, 116, 60), 16.0, 5.0),
    ("sidewalk", (160, 156, 148), 4.0, 4.0),
    ("slab_seam", (140, 136, 128), 4.0, 4.0),
    ("kerb", (196, 194, 188), 0.0, 3.0),
    ("asphalt", (76, 77, 80), 8.0, 2.5),
    ("paint", (226, 226, 220), 3.0, 4.0),
)
_GRASS, _SIDEWALK, _SEAM, _KERB, _ASPHALT, _PAINT = range(len(SURFACES))


def smooth_noise(shape: tuple[int, int], cell: int, rng: np.random.Generator, coarse: int = 4) -> np.ndarray:
    """(H, W) float32 value noise in [-1, 1] with features ``cell`` pixels across.

    Interpolated bilinearly at 1/``coarse`` of the resolution, then repeated: the steps are far
    below the feature size and it is ~16 times cheaper."""
    h, w = -(-shape[0] // coarse), -(-shape[1] // coarse)
    c = max(1, cell // coarse)
    low = rng.uniform(-1.0, 1.0, (h // c + 2, w // c + 2)).astype(np.float32)
    y = (np.arange(h, dtype=np.float32) + 0.5) / c
    x = (np.arange(w, dtype=np.float32) + 0.5) / c
    y0, x0 = y.astype(np.int64), x.astype(np.int64)
    fy, fx = (y - y0)[:, None], (x - x0)[None, :]
    rows = low[y0] * (1 - fy) + low[y0 + 1] * fy
    small = rows[:, x0] * (1 - fx) + rows[:, x0 + 1] * fx
    return np.repeat(np.repeat(small, coarse, axis=0), coarse, axis=1)[: shape[0], : shape[1]]


def _paint_markings(paint: np.ndarray, layout: Layout, grid: Grid) -> None:
    """Set ``paint`` (H, W) bool where lines are painted."""
    half, reach = layout.half_road, layout.junction_reach
    zebra_lo = reach + CROSSWALK_START
    stop_at = zebra_lo + CROSSWALK_WIDTH + 0.6
    for r, (a, b) in enumerate(layout.roads):
        length = float(np.linalg.norm(layout.nodes[b] - layout.nodes[a]))
        ends = {a: layout.degree(a) >= 3, b: layout.degree(b) >= 3}
        lo = stop_at + STOP_LINE_WIDTH + 1.0 if ends[a] else reach + 1.0
        hi = length - (stop_at + STOP_LINE_WIDTH + 1.0 if ends[b] else reach + 1.0)
        for s in np.arange(lo, hi, sum(DASH)):
            paint[
                _rect(
                    grid, *_road_box(layout, r, (-LINE_WIDTH / 2, LINE_WIDTH / 2), (s, min(s + DASH[0], hi)))
                )
            ] = True
        for node, far in ((a, False), (b, True)):
            if ends[node]:
                _paint_junction_end(paint, layout, grid, r, length, far, half, zebra_lo, stop_at)


def _paint_junction_end(
    paint: np.ndarray,
    layout: Layout,
    grid: Grid,
    road: int,
    length: float,
    far: bool,
    half: float,
    zebra_lo: float,
    stop_at: float,
) -> None:
    """Stop line and zebra crossing where ``road`` meets a junction (at its far end if ``far``)."""

    def along(x0: float, x1: float) -> tuple[float, float]:
        return (length - x1, length - x0) if far else (x0, x1)

    # the lane that arrives at this node is the left half (lateral < 0) at a, right half at b
    lane = (0.0, half) if far else (-half, 0.0)
    paint[_rect(grid, *_road_box(layout, road, lane, along(stop_at, stop_at + STOP_LINE_WIDTH)))] = True
    for y in np.arange(-half + 0.25, half - 0.25, sum(ZEBRA)):
        paint[
            _rect(
                grid, *_road_box(layout, road, (y, y + ZEBRA[0]), along(zebra_lo, zebra_lo + CROSSWALK_WIDTH))
            )
        ] = True


def _kerb(lab: np.ndarray, px: int = 2) -> np.ndarray:
    """Sidewalk texels within ``px`` texels of tarmac."""
    tarmac = lab >= JUNCTION
    near = tarmac.copy()
    for k in range(1, px + 1):
        near[k:] |= tarmac[:-k]
        near[:-k] |= tarmac[k:]
        near[:, k:] |= tarmac[:, :-k]
        near[:, :-k] |= tarmac[:, k:]
    return near & (lab == SIDEWALK)


@dataclass
class PaintedTown:
    """Level-0 base colours and the masks the weather needs."""

    grid: Grid
    rgb: np.ndarray  # (H, W, 3) uint8
    asphalt: np.ndarray  # (H, W) uint8 255 on unpainted tarmac
    puddle: np.ndarray  # (H, W) uint8 0..255 puddle-prone-ness on tarmac
    ground: np.ndarray  # (H, W) uint8 255 on sidewalk (wet darkening)


def paint_town(layout: Layout) -> PaintedTown:
    """Paint the town at ``TEXEL`` m/px (deterministic: the noise comes from ``layout.decor.seed``)."""
    grid = Grid.around(layout, TEXEL, TEXTURE_MARGIN)
    rng = np.random.default_rng(layout.decor.seed + 7)
    if getattr(layout, "paths", None):  # a network town (sncm.simulator.network_surface)
        from sncm.simulator.network_lanes import NetworkLaneGraph
        from sncm.simulator.network_surface import network_labels, network_markings

        lanes = NetworkLaneGraph(layout)
        lab = network_labels(layout, lanes, grid)
        paint = np.zeros(lab.shape, dtype=bool)
        network_markings(paint, layout, lanes, grid)
    else:
        lab = rasterize_labels(layout, grid)
        paint = np.zeros(lab.shape, dtype=bool)
        _paint_markings(paint, layout, grid)
    shape = lab.shape
    tarmac = lab >= JUNCTION
    paint &= tarmac
    i = np.arange(shape[0])[:, None]
    j = np.arange(shape[1])[None, :]
    kind = np.full(shape, _GRASS, dtype=np.uint8)
    sidewalk = lab == SIDEWALK
    kind[sidewalk] = _SIDEWALK
    kind[sidewalk & (((i % 8) == 0) | ((j % 8) == 0))] = _SEAM  # 1 m paving slabs
    kind[_kerb(lab)] = _KERB
    kind[tarmac] = _ASPHALT
    kind[paint] = _PAINT
    base = np.array([rgb for _, rgb, _, _ in SURFACES], dtype=np.float32)
    blotch = np.array([b for *_, b, _ in SURFACES], dtype=np.float32)
    grain = np.array([g for *_, g in SURFACES], dtype=np.float32)
    light = blotch[kind] * smooth_noise(shape, 32, rng)  # 4 m blotches
    light += grain[kind] * rng.standard_normal(shape, dtype=np.float32)
    rgb = np.clip(base[kind] + light[..., None], 0, 255).astype(np.uint8)
    del light
    puddle = np.clip((smooth_noise(shape, 20, rng, coarse=2) + 1.0) * 127.5, 0, 255).astype(np.uint8)
    return PaintedTown(
        grid,
        rgb,
        (tarmac & ~paint).astype(np.uint8) * 255,
        np.where(tarmac, puddle, 0).astype(np.uint8),
        sidewalk.astype(np.uint8) * 255,
    )


def _half(img: np.ndarray) -> np.ndarray:
    h, w = img.shape[0] // 2 * 2, img.shape[1] // 2 * 2
    x = img[:h, :w].astype(np.uint16)
    s = x[0::2, 0::2] + x[1::2, 0::2] + x[0::2, 1::2] + x[1::2, 1::2]
    return ((s + 2) // 4).astype(np.uint8)


@dataclass
class MipChain:
    """The levels of each painted layer, coarsest last."""

    grid: Grid
    rgb: list[np.ndarray]
    asphalt: list[np.ndarray]
    puddle: list[np.ndarray]
    ground: list[np.ndarray]

    @property
    def shapes(self) -> list[tuple[int, int]]:
        return [x.shape[:2] for x in self.rgb]

    @property
    def offsets(self) -> np.ndarray:
        sizes = [h * w for h, w in self.shapes]
        return np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)


def build_mips(painted: PaintedTown, levels: int = MIP_LEVELS) -> MipChain:
    layers = {k: [getattr(painted, k)] for k in ("rgb", "asphalt", "puddle", "ground")}
    for _ in range(levels - 1):
        for chain in layers.values():
            chain.append(_half(chain[-1]))
    return MipChain(painted.grid, **layers)


def bake(mips: MipChain, weather: Weather) -> np.ndarray:
    """(M,) atlas of every level under ``weather``'s light, with its wet road and puddles, packed
    as uint32 RGBA (R in the low byte) so one gather fetches a whole texel."""
    out = np.empty(sum(h * w for h, w in mips.shapes), dtype=np.uint32)
    reflection = np.asarray(weather.sky_horizon, dtype=np.float32) * 0.8
    threshold = 1.0 - 0.3 * weather.puddles  # only the highest parts of the puddle noise hold water
    for off, rgb, asph, pud, grd in zip(
        mips.offsets, mips.rgb, mips.asphalt, mips.puddle, mips.ground, strict=True
    ):
        n = rgb.shape[0] * rgb.shape[1]
        flat_rgb = rgb.reshape(n, 3)
        masks = [m.reshape(n) for m in (asph, pud, grd)]
        for a in range(0, n, 1 << 20):  # chunks keep the float copies small
            b = min(n, a + (1 << 20))
            x = flat_rgb[a:b].astype(np.float32)
            road = masks[0][a:b, None].astype(np.float32) / 255.0
            if weather.wetness > 0:
                x *= 1.0 - road * 0.38 * weather.wetness
                x *= 1.0 - masks[2][a:b, None].astype(np.float32) / 255.0 * 0.18 * weather.wetness
            if weather.puddles > 0:
                p = masks[1][a:b, None].astype(np.float32) / 255.0
                water = np.clip((p - threshold) / 0.06, 0.0, 1.0) * road
                x = x * (1 - 0.6 * water) + reflection * 0.6 * water
            c = weather.colour(x).astype(np.uint32)
            out[off + a : off + b] = c[:, 0] | (c[:, 1] << 8) | (c[:, 2] << 16) | np.uint32(0xFF000000)
    return out


_MIPS: dict[int, tuple[Layout, MipChain]] = {}
_ATLASES: dict[tuple[int, int], np.ndarray] = {}
MAX_CACHED_ATLASES = 3  # each is ~25 MB for town01


def town_mips(layout: Layout) -> MipChain:
    """The mip chain of a town, painted once per process (~1 s for town01)."""
    key = id(layout)
    if key not in _MIPS:
        _MIPS[key] = (layout, build_mips(paint_town(layout)))  # holding the layout keeps its id unique
    return _MIPS[key][1]


def town_atlas(layout: Layout, weather: Weather) -> np.ndarray:
    """The atlas of a town baked under a weather; the last few are kept per process."""
    key = (id(layout), weather.id)
    if key not in _ATLASES:
        if len(_ATLASES) >= MAX_CACHED_ATLASES:
            _ATLASES.pop(next(iter(_ATLASES)))
        _ATLASES[key] = bake(town_mips(layout), weather)
    return _ATLASES[key]
