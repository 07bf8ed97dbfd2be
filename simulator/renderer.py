"""Draws camera frames of a ``World``: textured ground, sky, haze, solids, rain and sensor noise.

Drawing only: it reads the world's state and never changes it (HighwayEnv's split between the
simulation core and its graphics). Frames are composed in a packed RGBA (uint32) buffer, so a
texel or a pixel moves as one number; haze and rain blend all channels at once with masks
(``_blend``). See ``camera`` for the rig and ``solids`` for boxes and billboards.
"""

from __future__ import annotations

import math

import numpy as np

from sncm.simulator.camera import CameraRig, ground_rays
from sncm.simulator.decor import POLE_HEIGHT, POLE_RADIUS, TREE_CROWN_RADIUS
from sncm.simulator.kinematics import CAR_HEIGHT, CAR_LENGTH, CAR_WIDTH
from sncm.simulator.solids import BB, BX, Rasteriser, board_rows, box_rows, face_shades, pack_rgb
from sncm.simulator.texture import MIP_LEVELS, TEXEL, town_atlas, town_mips
from sncm.simulator.town import Town
from sncm.simulator.weather import Weather, get_weather

MAX_GROUND_DISTANCE = 250.0  # [m] beyond, the ground is drawn as haze
DRAW_DISTANCE = {"vehicle": 90.0, "pedestrian": 50.0, "tree": 60.0, "pole": 40.0, "building": 110.0}  # [m]
HAZE_MIN = 3  # [1/256] haze shares below this (about 1 %) are not blended
N_RAIN_LAYERS = 6
N_NOISE_FRAMES = 4
RB, G, ALPHA = np.uint32(0x00FF00FF), np.uint32(0x0000FF00), np.uint32(0xFF000000)
BASE_COLOURS = {
    "skin": (205, 160, 130),
    "trousers": (45, 45, 60),
    "glass": (38, 48, 60),
    "tyres": (22, 22, 24),
    "trunk": (88, 64, 44),
    "leaves": (52, 100, 46),
    "pole": (120, 122, 128),
}
CAR_PAINTS = (
    (170, 30, 30),
    (30, 60, 150),
    (205, 205, 210),
    (25, 25, 28),
    (90, 95, 100),
    (200, 170, 40),
    (40, 110, 60),
    (120, 40, 110),
)
CLOTHES = (
    (180, 40, 40),
    (40, 70, 160),
    (60, 140, 70),
    (200, 180, 60),
    (220, 220, 220),
    (40, 40, 40),
    (150, 90, 40),
)
# (bottom, top, half width) of billboard parts [m]
PEDESTRIAN_PARTS = ((0.0, 0.86, 0.16), (0.84, 1.46, 0.23), (1.45, 1.75, 0.11))
FALLEN_PEDESTRIAN = (0.0, 0.3, 0.5)
# trunk, then the crown as a trapezoid (bottom, top relative to the tree's height, half widths at both)
TREE_TRUNK = (0.0, 2.8, 0.2)
TREE_CROWN = (2.2, 0.0, TREE_CROWN_RADIUS, 0.45)


def _blend(x: np.ndarray, keep: np.ndarray, add_rb: np.ndarray, add_g: np.ndarray) -> np.ndarray:
    """Per-channel ``(x * keep + add) >> 8`` on packed RGBA; ``keep`` in 0..256."""
    rb = x & RB  # a new array: the rest runs in place
    rb *= keep
    rb += add_rb
    rb >>= 8
    rb &= RB
    g = x & G
    g *= keep
    g += add_g
    g >>= 8
    g &= G
    rb |= g
    rb |= ALPHA
    return rb


class Renderer:
    """Renders ``rig`` frames of a town under a weather."""

    def __init__(self, town: Town, rig: CameraRig | None = None, weather: int | str | Weather = 1) -> None:
        self.town, self.rig = town, rig or CameraRig()
        self.h, self.w = self.rig.out_height, self.rig.out_width
        self.rays = ground_rays(self.rig, MAX_GROUND_DISTANCE)
        self._ground_lookup()
        self.raster = Rasteriser(self.rig)
        self._rgb_works = False
        probe = np.random.default_rng(0).integers(0, 2**32, self.h * self.w, dtype=np.uint32)
        self._rgb_works = bool(np.array_equal(self._to_rgb_fast(probe), self._to_rgb(probe)))
        self.weather: Weather | None = None
        self.set_weather(weather)

    def _ground_lookup(self) -> None:
        mips = town_mips(self.town.layout)
        g = self.rays
        level = np.clip(np.floor(np.log2(np.maximum(g.footprint, 1e-6) / TEXEL)), 0, MIP_LEVELS - 1).astype(
            np.int64
        )
        shapes = np.array(mips.shapes)  # (L, 2) rows, cols
        inv = (1.0 / (TEXEL * 2.0**level)).astype(np.float32)
        self._inv = inv
        # car-frame hit points in texels of their level, as complex numbers: one multiplication rotates them
        self._hits = (g.x * inv + 1j * (g.y * inv)).astype(np.complex64)
        self._cols = (shapes[level, 1] - 1).astype(np.float32)
        self._rows = (shapes[level, 0] - 1).astype(np.float32)
        self._width = shapes[level, 1].astype(np.int32)
        self._offset = mips.offsets[level].astype(np.int32)
        self._origin = (mips.grid.x0, mips.grid.y0)
        self._zeros = np.zeros(len(inv), np.float32)  # np.maximum with an array is cheaper than with 0.0
        self.level = level
        px = g.pixels
        contiguous = len(px) and px[-1] - px[0] + 1 == len(px)
        self._target = slice(int(px[0]), int(px[-1]) + 1) if contiguous else px  # a slice is cheaper to write

    def set_weather(self, weather: int | str | Weather) -> None:
        """Switch presets: bakes (or fetches) the texture and precomputes sky, haze, rain and noise."""
        w = get_weather(weather)
        if w == self.weather:
            return
        self.weather = w
        self.atlas = town_atlas(self.town.layout, w)
        self.background = pack_rgb(self._background(w))
        a = np.round((1.0 - np.exp(-self.rays.distance / w.visibility)) * 256).astype(np.uint32)
        # pixels run far to near: past the last one with a visible share of haze, none is blended
        hazy = np.flatnonzero(a >= HAZE_MIN)
        self._hazy = int(hazy[-1]) + 1 if len(hazy) else 0
        a = a[: self._hazy]
        haze = pack_rgb(np.asarray(w.haze))
        self._keep = np.uint32(256) - a
        self._haze_rb, self._haze_g = (haze & RB) * a, (haze & G) * a
        rng = np.random.default_rng(w.id)
        self._rain = [self._rain_layer(w, rng) for _ in range(N_RAIN_LAYERS)] if w.rain > 0 else []
        self._rain_rb = (pack_rgb(np.array([205, 208, 212])) & RB) * np.uint32(80)
        self._rain_g = (pack_rgb(np.array([205, 208, 212])) & G) * np.uint32(80)
        self._noise = (
            [
                rng.normal(0, w.noise, (self.h, self.w, 3)).round().astype(np.int16)
                for _ in range(N_NOISE_FRAMES)
            ]
            if w.noise > 0
            else []
        )
        self.raster.set_weather(w)
        self._colours = {k: w.colour(np.asarray(v, np.float64)) for k, v in BASE_COLOURS.items()}
        self._paints = w.colour(np.array(CAR_PAINTS, np.float64))
        self._clothes = w.colour(np.array(CLOTHES, np.float64))
        dec = self.town.decor
        shade = face_shades(np.zeros(len(dec.buildings)))  # (B, 5)
        self._building_colours = w.colour(
            dec.building_colour[:, None, :].astype(np.float64) * shade[..., None]
        )
        self._static_rows()
        self._dynamic_templates()

    def _background(self, w: Weather) -> np.ndarray:
        rows = np.arange(self.h) + 0.5
        hz = self.rig.horizon_row
        t = np.clip((hz - rows) / max(hz, 1.0), 0.0, 1.0) ** 0.7
        sky = (
            np.asarray(w.sky_horizon, np.float64) * (1 - t[:, None])
            + np.asarray(w.sky_top, np.float64) * t[:, None]
        )
        img = np.repeat(sky[:, None, :], self.w, axis=1).reshape(-1, 3)
        img[self.rays.far] = w.haze
        return img

    def _rain_layer(self, w: Weather, rng: np.random.Generator) -> np.ndarray:
        idx = []
        for _ in range(int(250 * w.rain)):
            r, c, length = rng.integers(0, self.h), rng.integers(0, self.w), rng.integers(3, 9)
            rr = r + np.arange(length)
            cc = (c + 0.3 * np.arange(length)).astype(int)
            ok = (rr < self.h) & (cc < self.w)
            idx.append(rr[ok] * self.w + cc[ok])
        return np.unique(np.concatenate(idx))

    # -- drawing ----------------------------------------------------------------------------------
    def render(self, world) -> np.ndarray:
        """The (H, W, 3) uint8 frame the camera of ``world``'s ego car sees now."""
        ego = world.ego
        buf = self.background.copy()
        buf[self._target] = self._ground(ego.x, ego.y, ego.heading)
        boxes, boards = self._solids(world)
        self.raster.draw(buf, ego, boxes, boards)
        rng = world.rngs["render"]
        if self._rain:
            idx = self._rain[int(rng.integers(len(self._rain)))]
            buf[idx] = _blend(buf[idx], np.uint32(176), self._rain_rb, self._rain_g)
        img = self._to_rgb(buf)
        if self._noise:
            noisy = np.add(img, self._noise[int(rng.integers(len(self._noise)))], dtype=np.int16)
            return np.clip(noisy, 0, 255, out=noisy).astype(np.uint8)
        return img

    def _to_rgb_fast(self, buf: np.ndarray) -> np.ndarray:
        saved, self._rgb_works = self._rgb_works, True
        try:
            return self._to_rgb(buf)
        finally:
            self._rgb_works = saved

    def _to_rgb(self, buf: np.ndarray) -> np.ndarray:
        """Packed RGBA (H*W,) -> a new contiguous (H, W, 3) uint8 frame.

        Writing each uint32 three bytes after the last (an unaligned, overlapping view) lets the
        next pixel overwrite the alpha byte; ~10x faster than a strided copy. ``_rgb_works`` checks
        once that numpy writes such a view in order, else the plain copy is used."""
        if self._rgb_works:
            out = np.empty(self.h * self.w * 3 + 1, dtype=np.uint8)
            np.ndarray((self.h * self.w,), dtype=np.uint32, buffer=out, strides=(3,))[:] = buf
            return out[:-1].reshape(self.h, self.w, 3)
        return np.ascontiguousarray(buf.view(np.uint8).reshape(self.h, self.w, 4)[:, :, :3])

    def _ground(self, x: float, y: float, heading: float) -> np.ndarray:
        rotated = self._hits * np.complex64(complex(math.cos(heading), math.sin(heading)))
        col = rotated.real + (x - self._origin[0]) * self._inv  # texel column and row at each pixel's level
        row = rotated.imag + (y - self._origin[1]) * self._inv
        np.maximum(np.minimum(col, self._cols, out=col), self._zeros, out=col)  # beyond the texture: its edge
        np.maximum(np.minimum(row, self._rows, out=row), self._zeros, out=row)
        flat = row.astype(np.int32) * self._width
        flat += col.astype(np.int32)
        flat += self._offset
        texels = np.take(self.atlas, flat)
        k = self._hazy
        texels[:k] = _blend(texels[:k], self._keep, self._haze_rb, self._haze_g)
        return texels

    # -- scene -> solids ----------------------------------------------------------------------------
    def _static_rows(self) -> None:
        """Rows of the town's trees, poles and buildings under the current weather, with the
        reference point, draw distance and size each is culled by."""
        dec, col = self.town.decor, self._colours
        t = dec.trees
        z0, z1, hw = TREE_TRUNK
        boards = [board_rows(t[:, 0], t[:, 1], z0, z1, hw, t[:, 0], t[:, 1], 0, col["trunk"])]
        z0, z1, hw, top = TREE_CROWN
        boards.append(
            board_rows(
                t[:, 0], t[:, 1], z0, dec.tree_height + z1, hw, t[:, 0], t[:, 1], 1, col["leaves"], hw_top=top
            )
        )
        boards.append(
            board_rows(
                dec.poles[:, 0],
                dec.poles[:, 1],
                0.0,
                POLE_HEIGHT,
                POLE_RADIUS,
                dec.poles[:, 0],
                dec.poles[:, 1],
                0,
                col["pole"],
            )
        )
        self._boards = np.concatenate(boards)
        n_tree = len(dec.trees)
        self._board_reach = np.concatenate(
            [np.full(2 * n_tree, DRAW_DISTANCE["tree"]), np.full(len(dec.poles), DRAW_DISTANCE["pole"])]
        )
        self._board_size = np.concatenate(
            [np.full(2 * n_tree, 2 * TREE_CROWN_RADIUS), np.full(len(dec.poles), 1.0)]
        )
        b = dec.buildings
        bx, by = (b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2
        self._boxes = box_rows(
            bx,
            by,
            0.0,
            (b[:, 2] - b[:, 0]) / 2,
            (b[:, 3] - b[:, 1]) / 2,
            0.0,
            dec.building_height,
            self._building_colours,
            bx,
            by,
            0,
        )
        self._box_size = np.hypot(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]) / 2
        # culling runs once per frame over the static rows followed by the cars and pedestrians
        self._static_xy = (
            np.concatenate([self._boards[:, BB["rx"]], self._boxes[:, BX["rx"]]]),
            np.concatenate([self._boards[:, BB["ry"]], self._boxes[:, BX["ry"]]]),
        )
        self._cull: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

    def _cull_sizes(self, n_cars: int, n_peds: int) -> tuple[np.ndarray, np.ndarray]:
        """Draw distances and sizes [m] of the static rows, ``n_cars`` cars and ``n_peds`` pedestrians."""
        key = (n_cars, n_peds)
        if key not in self._cull:
            nx = len(self._boxes)
            reach = np.concatenate(
                [
                    self._board_reach,
                    np.full(nx, DRAW_DISTANCE["building"]),
                    np.full(n_cars, DRAW_DISTANCE["vehicle"]),
                    np.full(n_peds, DRAW_DISTANCE["pedestrian"]),
                ]
            )
            size = np.concatenate(
                [self._board_size, self._box_size, np.full(n_cars, CAR_LENGTH), np.full(n_peds, 1.0)]
            )
            self._cull[key] = (reach, size)
        return self._cull[key]

    def _solids(self, world) -> tuple[np.ndarray, np.ndarray]:
        ego, r = world.ego, self.raster
        t, peds = world.traffic, world.pedestrians
        nb, nx, nt, n_peds = len(self._boards), len(self._boxes), t.n, peds.n
        reach, size = self._cull_sizes(nt, n_peds)
        sx, sy = self._static_xy
        x = np.concatenate([sx, t.x, peds.xy[:, 0]]) if nt or n_peds else sx
        y = np.concatenate([sy, t.y, peds.xy[:, 1]]) if nt or n_peds else sy
        idx = r.visible(x, y, ego, reach, size)  # ascending: boards, boxes, cars, pedestrians
        a, b, c = idx.searchsorted((nb, nb + nx, nb + nx + nt)).tolist()
        boards, boxes = [self._boards[idx[:a]]], [self._boxes[idx[a:b] - nb]]
        if c > b:
            i = idx[b:c] - (nb + nx)
            boxes.append(self._cars(t.x[i], t.y[i], t.h[i], t.colour[i]))
        if len(idx) > c:
            i = idx[c:] - (nb + nx + nt)
            boards.append(self._pedestrians(peds.xy[i], peds.shirt[i], peds.down[i]))
        return np.concatenate(boxes), np.concatenate(boards)

    def _dynamic_templates(self) -> None:
        """Rows of a car (tyres, body, cabin) for each paint and of a pedestrian for each outfit, at
        the origin; a frame only moves them. Cars are shaded in their own frame (front and back
        darker than the sides), which needs no per-frame lighting."""
        hl, hw = CAR_LENGTH / 2, CAR_WIDTH / 2
        shade = np.array([0.7, 0.7, 0.85, 0.85, 1.05])[:, None]
        glass = self._colours["glass"] * shade
        tyres = np.broadcast_to(self._colours["tyres"], (5, 3))
        cars = []
        for paint in self._paints:
            cars.append(
                np.concatenate(
                    [
                        box_rows(0.0, 0.0, 0.0, hl * 0.93, hw * 0.97, 0.0, 0.38, tyres[None], 0.0, 0.0, 0),
                        box_rows(0.0, 0.0, 0.0, hl, hw, 0.32, 0.95, (paint * shade)[None], 0.0, 0.0, 1),
                        box_rows(
                            -0.25, 0.0, 0.0, hl * 0.55, hw * 0.86, 0.95, CAR_HEIGHT, glass[None], 0.0, 0.0, 2
                        ),
                    ]
                )
            )
        self._car_rows = np.stack(cars)  # (paints, 3, BOX_WIDTH); the cabin sits 0.25 m back
        peds = []
        for cloth in self._clothes:
            colours = (self._colours["trousers"], cloth, self._colours["skin"])
            peds.append(
                np.concatenate(
                    [
                        board_rows(0.0, 0.0, z0, z1, hw, 0.0, 0.0, k, colours[k])
                        for k, (z0, z1, hw) in enumerate(PEDESTRIAN_PARTS)
                    ]
                )
            )
        self._ped_rows = np.stack(peds)  # (outfits, 3, 11)

    def _cars(self, x, y, h, paint) -> np.ndarray:
        """Rows of three boxes per car: tyres, body, cabin."""
        rows = self._car_rows[paint % len(self._car_rows)]  # (n, 3, W) copies
        c, s = np.cos(h)[:, None], np.sin(h)[:, None]
        off = rows[:, :, BX["x"]]
        rows[:, :, BX["x"]] = x[:, None] + off * c
        rows[:, :, BX["y"]] = y[:, None] + off * s
        rows[:, :, BX["yaw"]] = h[:, None]
        rows[:, :, BX["rx"]] = x[:, None]
        rows[:, :, BX["ry"]] = y[:, None]
        return rows.reshape(-1, rows.shape[-1])

    def _pedestrians(self, xy, shirt, down) -> np.ndarray:
        """Rows of three billboards per pedestrian (legs, torso, head); a fallen one is one low slab."""
        rows = self._ped_rows[shirt % len(self._ped_rows)]  # (n, 3, 11) copies
        for k in ("x", "rx"):
            rows[:, :, BB[k]] = xy[:, 0, None]
        for k in ("y", "ry"):
            rows[:, :, BB[k]] = xy[:, 1, None]
        if down.any():
            rows[down, 0, BB["z1"]], rows[down, 0, BB["hw"]] = FALLEN_PEDESTRIAN[1], FALLEN_PEDESTRIAN[2]
            rows[down, 1:, BB["z1"]] = rows[down, 1:, BB["z0"]]  # nothing above the slab
        return rows.reshape(-1, rows.shape[-1])
