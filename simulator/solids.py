"""Solids in camera frames: upright boxes (cars, buildings) and billboards (pedestrians, trees,
poles), rasterised together in one vectorised pass. Drawing only.

Every solid becomes flat convex polygons: the faces of a box that look towards the camera, or one
camera-facing rectangle for a billboard. They are sorted far to near (painter's algorithm),
clipped to the near plane, cut into one vertical span per image column they cover, and the spans
into pixels, all with array operations; the pixels are written into a packed RGBA (uint32) frame
in that order, so nearer polygons overwrite farther ones (numpy assigns repeated indices in order;
``tests/simulator/test_camera.py`` checks that a near car hides a far one).

Solids travel as row matrices (one row per box or billboard part) so that selecting the visible
ones is a single indexing operation: see ``BOX_COLUMNS`` and ``BOARD_COLUMNS``.
"""

from __future__ import annotations

import math

import numpy as np

from sncm.simulator.camera import CameraRig
from sncm.simulator.weather import Weather

NEAR = 0.25  # [m] near clipping plane
SUN = np.array([-0.45, -0.55, 0.70]) / np.linalg.norm([-0.45, -0.55, 0.70])  # where the light comes from
# Row layouts. Every solid carries the reference point (rx, ry) of the object it belongs to, which
# sorts the parts of one object together, and its part number, which orders them.
BOX_COLUMNS = ("x", "y", "yaw", "hl", "hw", "z0", "z1", "rx", "ry", "part")  # then 5 x RGB face colours
BOARD_COLUMNS = (
    "x",
    "y",
    "z0",
    "z1",
    "hw",
    "hw_top",
    "rx",
    "ry",
    "part",
    "r",
    "g",
    "b",
)  # half widths at foot, top
BX = {k: i for i, k in enumerate(BOX_COLUMNS)}
BB = {k: i for i, k in enumerate(BOARD_COLUMNS)}
BOX_WIDTH = len(BOX_COLUMNS) + 15
# Box corners in the box frame: (x sign, y sign, bottom 0 / top 1); faces +x, -x, +y, -y, top.
CORNERS = np.array(
    [(1, -1, 0), (1, 1, 0), (-1, 1, 0), (-1, -1, 0), (1, -1, 1), (1, 1, 1), (-1, 1, 1), (-1, -1, 1)], float
)
FACES = np.array([(0, 1, 5, 4), (2, 3, 7, 6), (1, 2, 6, 5), (3, 0, 4, 7), (5, 6, 7, 4)])
FACE_NORMALS = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
NEXT = {4: [1, 2, 3, 0], 5: [1, 2, 3, 4, 0]}  # the next vertex of a quad or a (padded) pentagon


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) colours 0-255 -> (...,) uint32 with R in the low byte (little-endian RGBA view)."""
    c = np.minimum(np.maximum(np.asarray(rgb), 0), 255).astype(np.uint32)  # np.clip, cheaper
    return c[..., 0] | (c[..., 1] << 8) | (c[..., 2] << 16) | np.uint32(0xFF000000)


def face_shades(yaw: np.ndarray) -> np.ndarray:
    """(B, 5) brightness of box faces (+x, -x, +y, -y, top) for box yaws [rad] under ``SUN``."""
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    nx = FACE_NORMALS[:, 0] * c - FACE_NORMALS[:, 1] * s  # (B, 4) world normals
    ny = FACE_NORMALS[:, 0] * s + FACE_NORMALS[:, 1] * c
    sun = SUN[:2] / np.linalg.norm(SUN[:2])
    side = 0.62 + 0.38 * np.clip(nx * sun[0] + ny * sun[1], 0.0, 1.0)
    return np.concatenate([side, np.full((len(yaw), 1), 1.05)], axis=1)


def box_rows(x, y, yaw, hl, hw, z0, z1, colours, rx, ry, part) -> np.ndarray:
    """(n, BOX_WIDTH) rows from per-box arrays (scalars broadcast); ``colours`` is (n, 5, 3)."""
    n = len(np.atleast_1d(x))
    cols = [
        np.broadcast_to(np.asarray(v, np.float64), (n,)) for v in (x, y, yaw, hl, hw, z0, z1, rx, ry, part)
    ]
    return np.concatenate([np.stack(cols, axis=1), np.asarray(colours, np.float64).reshape(n, 15)], axis=1)


def board_rows(x, y, z0, z1, hw, rx, ry, part, colours, hw_top=None) -> np.ndarray:
    """(n, len(BOARD_COLUMNS)) rows from per-billboard arrays; ``colours`` is (n, 3). A billboard is
    a trapezoid: ``hw`` [m] each side at its foot, ``hw_top`` (default ``hw``) at its top."""
    n = len(np.atleast_1d(x))
    top = hw if hw_top is None else hw_top
    cols = [np.broadcast_to(np.asarray(v, np.float64), (n,)) for v in (x, y, z0, z1, hw, top, rx, ry, part)]
    return np.concatenate(
        [np.stack(cols, axis=1), np.broadcast_to(np.asarray(colours, np.float64), (n, 3))], axis=1
    )


class Rasteriser:
    """Rasterises box and billboard rows for one rig into a packed (H*W,) uint32 frame."""

    def __init__(self, rig: CameraRig) -> None:
        self.rig = rig
        self.h, self.w = rig.out_height, rig.out_width
        self.fx, self.fy, self.cx, self.cy = rig.intrinsics
        right, down, fwd = rig.axes()
        self.rot = np.stack([right, down, fwd])  # car -> camera
        self.origin = rig.origin
        self.tan_half = math.tan(math.radians(rig.fov_deg) / 2)
        self._arange = self._arange_w = np.zeros(0, dtype=np.int64)
        self.haze = np.zeros(3)
        self.visibility = 1e9

    def set_weather(self, weather: Weather) -> None:
        self.haze = np.asarray(weather.haze, dtype=np.float64)
        self.visibility = weather.visibility

    def camera_xy(self, ego) -> tuple[float, float]:
        """World position [m] of the camera of ``ego``."""
        c, s = math.cos(ego.heading), math.sin(ego.heading)
        return ego.x + c * self.origin[0] - s * self.origin[1], ego.y + s * self.origin[0] + c * self.origin[
            1
        ]

    def visible(self, x: np.ndarray, y: np.ndarray, ego, max_distance, size) -> np.ndarray:
        """Indices of world points (objects ``size`` m across) that may be in view within ``max_distance``."""
        c, s = math.cos(ego.heading), math.sin(ego.heading)
        dx, dy = x - ego.x, y - ego.y
        fwd = dx * c + dy * s - self.origin[0]
        lateral = np.abs(dy * c - dx * s - self.origin[1])
        ok = (
            (fwd > -size)
            & (fwd < max_distance)
            & (lateral < np.maximum(fwd, 0.0) * self.tan_half + size + 1.0)
        )
        return ok.nonzero()[0]  # 1-D: cheaper than np.flatnonzero

    # -- rows -> camera-frame polygons -------------------------------------------------------------
    def _to_camera(self, car: np.ndarray) -> np.ndarray:
        """Car-frame points (..., 3) -> camera frame, as one matrix product."""
        shape = car.shape
        return ((car.reshape(-1, 3) - self.origin) @ self.rot.T).reshape(shape)

    def _box_polygons(self, b: np.ndarray, ego, c: float, s: float):
        """Faces of boxes that look at the camera: (F, 4, 3) camera coords, (F, 3) colours and the
        sort keys (F, 3): rx, ry, part."""
        yaw = b[:, BX["yaw"]] - ego.heading  # box yaw in the car frame
        cb, sb = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        dx, dy = b[:, BX["x"]] - ego.x, b[:, BX["y"]] - ego.y
        bx, by = (dx * c + dy * s)[:, None], (dy * c - dx * s)[:, None]  # box centres in the car frame
        lx = CORNERS[:4, 0] * b[:, BX["hl"], None]  # (B, 4) footprint corners in the box frame
        ly = CORNERS[:4, 1] * b[:, BX["hw"], None]
        car = np.empty((len(b), 8, 3))
        car[:, :4, 0] = car[:, 4:, 0] = bx + lx * cb - ly * sb
        car[:, :4, 1] = car[:, 4:, 1] = by + lx * sb + ly * cb
        car[:, :4, 2] = b[:, BX["z0"], None]
        car[:, 4:, 2] = b[:, BX["z1"], None]
        cam = self._to_camera(car)
        # which faces look at the camera: its position in each box's frame against the half sizes
        ox, oy = self.origin[0] - bx[:, 0], self.origin[1] - by[:, 0]
        px, py = ox * cb[:, 0] + oy * sb[:, 0], oy * cb[:, 0] - ox * sb[:, 0]
        hl, hw = b[:, BX["hl"]], b[:, BX["hw"]]
        vis = np.empty((len(b), 5), dtype=bool)
        vis[:, 0], vis[:, 1], vis[:, 2], vis[:, 3] = px > hl, px < -hl, py > hw, py < -hw
        vis[:, 4] = b[:, BX["z1"]] < self.origin[2]
        bi, fi = np.nonzero(vis)
        polys = cam[bi[:, None], FACES[fi]]  # (F, 4, 3)
        colours = b[:, len(BOX_COLUMNS) :].reshape(len(b), 5, 3)[bi, fi]
        return polys, colours, b[bi, BX["rx"] : BX["part"] + 1]

    def _board_polygons(self, r: np.ndarray, ego, c: float, s: float):
        dx, dy = r[:, BB["x"]] - ego.x, r[:, BB["y"]] - ego.y
        car = np.empty((len(r), 2, 3))
        car[:, :, 0] = (dx * c + dy * s)[:, None]
        car[:, :, 1] = (dy * c - dx * s)[:, None]
        car[:, 0, 2], car[:, 1, 2] = r[:, BB["z0"]], r[:, BB["z1"]]
        cam = self._to_camera(car)  # (R, 2, 3) foot, head
        least = 0.6 * np.maximum(cam[:, 0, 2], NEAR) / self.fx  # [m] about a pixel: thin things stay visible
        foot, top = np.maximum(r[:, BB["hw"]], least), np.maximum(r[:, BB["hw_top"]], least)
        polys = cam[:, [0, 0, 1, 1]]  # foot-left, foot-right, head-right, head-left
        polys[:, 0, 0] -= foot
        polys[:, 1, 0] += foot
        polys[:, 2, 0] += top
        polys[:, 3, 0] -= top
        return polys, r[:, BB["r"] :], r[:, BB["rx"] : BB["part"] + 1]

    # -- polygons -> pixels ------------------------------------------------------------------------
    def draw(self, buf: np.ndarray, ego, boxes: np.ndarray | None, boards: np.ndarray | None) -> None:
        """Draw the solids into ``buf`` (H*W,) uint32 as seen from ``ego``'s camera."""
        c, s = math.cos(ego.heading), math.sin(ego.heading)
        parts = []
        if boxes is not None and len(boxes):
            parts.append(self._box_polygons(boxes, ego, c, s))
        if boards is not None and len(boards):
            parts.append(self._board_polygons(boards, ego, c, s))
        if not parts:
            return
        polys, colours, keys = (
            (np.concatenate(k) for k in zip(*parts, strict=True)) if len(parts) > 1 else parts[0]
        )
        if len(polys) == 0:
            return
        cx, cy = self.camera_xy(ego)
        dist = np.hypot(keys[:, 0] - cx, keys[:, 1] - cy)
        order = np.lexsort((keys[:, 2], -dist))  # far to near; an object's parts in their own order
        fade = (1.0 - np.exp(-dist[order] / self.visibility))[:, None]
        packed = pack_rgb(colours[order] * (1 - fade) + self.haze * fade)
        u, v, keep = self._project(polys[order])
        self._fill(buf, u, v, packed[keep])

    def _project(self, cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(F, 4, 3) camera-frame quads -> pixel polygons u, v (V, K) (near-clipped, vertex-major)
        and which quads were kept (K,).

        V is 4 unless a clipped quad became a pentagon, then 5; shorter polygons repeat their last
        vertex, a zero-length edge that never counts."""
        n_in = np.count_nonzero(cam[..., 2] >= NEAR, axis=1)
        keep = n_in.nonzero()[0]
        partial = np.flatnonzero(n_in[keep] < 4)  # among the kept
        p = cam[keep] if len(keep) < len(cam) else cam
        if len(partial):
            clipped, count = _clip_quads(p[partial])
            if count.max() == 5:
                p = p[:, [0, 1, 2, 3, 3]]
                p[partial] = clipped
            else:
                p = p.copy() if p is cam else p
                p[partial] = clipped[:, :4]
        pt = p.transpose(2, 1, 0)  # (3, V, K)
        inv_z = 1.0 / pt[2]
        u = pt[0] * inv_z
        v = pt[1] * inv_z
        u *= self.fx
        u += self.cx
        v *= self.fy
        v += self.cy
        return u, v, keep

    def _ranges(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """0..n-1, and the same times the frame width (cached, grown on demand)."""
        if len(self._arange) < n:
            self._arange = np.arange(max(n, 2 * len(self._arange)), dtype=np.int64)
            self._arange_w = self._arange * self.w
        return self._arange[:n], self._arange_w[:n]

    def _fill(self, buf: np.ndarray, u: np.ndarray, v: np.ndarray, colour: np.ndarray) -> None:
        """Fill polygons (vertex-major pixel coordinates u, v (V, K)) with packed colours (K,), in order."""
        w, h = self.w, self.h
        nv, k = u.shape
        c0 = np.minimum(np.maximum(np.ceil(u.min(axis=0) - 0.5), 0), w).astype(np.int64)
        c1 = np.minimum(np.maximum(np.floor(u.max(axis=0) - 0.5) + 1, 0), w).astype(np.int64)
        count = np.maximum(c1 - c0, 0)
        e = int(count.sum())
        if e == 0:
            return
        # one span per (polygon, column), polygon by polygon
        ar, _ = self._ranges(e)
        col = ar[:e] + np.repeat(c0 - (np.cumsum(count) - count), count)
        # each edge as v = slope * x + icpt over its x range [lo, hi]; vertical edges never count
        nxt = NEXT[nv]
        un, vn = u[nxt], v[nxt]
        du = un - u
        flat = np.abs(du) < 1e-9
        coef = np.empty((4 * nv, k))
        slope = coef[:nv]
        np.divide(vn - v, np.where(flat, 1.0, du), out=slope)
        np.subtract(v, slope * u, out=coef[nv : 2 * nv])
        np.minimum(u, un, out=coef[2 * nv : 3 * nv])
        np.maximum(u, un, out=coef[3 * nv :])
        coef[2 * nv : 3 * nv][flat] = np.inf
        coef[3 * nv :][flat] = -np.inf
        g = np.repeat(coef, count, axis=1)  # (4V, E)
        xs = col + 0.5
        at = g[:nv] * xs + g[nv : 2 * nv]
        hit = (xs >= g[2 * nv : 3 * nv]) & (xs <= g[3 * nv :])  # the column crosses this edge
        top = np.where(hit, at, np.inf).min(axis=0)
        bot = np.where(hit, at, -np.inf).max(axis=0)
        r0 = np.minimum(np.maximum(np.ceil(top - 0.5), 0), h).astype(np.int64)
        r1 = np.minimum(np.maximum(np.floor(bot - 0.5) + 1, 0), h).astype(np.int64)
        n = np.maximum(r1 - r0, 0)
        p = int(n.sum())
        if p == 0:
            return
        # pixel j of span i is at row r0[i] + (j - first[i]): its index is j * w + base[i]
        _, ar_w = self._ranges(p)
        base = (r0 - (np.cumsum(n) - n)) * w + col
        buf[ar_w[:p] + np.repeat(base, n)] = np.repeat(np.repeat(colour, count), n)


def clip_quads_near(quads: np.ndarray, near: float = NEAR) -> np.ndarray:
    """Clip quads (K, 4, 3) in camera coordinates to z >= ``near``: (K, 5, 3), padded by repeating
    the last vertex. Vectorised Sutherland-Hodgman: each edge contributes its start vertex if in
    front and its crossing point if it crosses; at most five of those eight slots are used."""
    return _clip_quads(quads, near)[0]


def _clip_quads(quads: np.ndarray, near: float = NEAR) -> tuple[np.ndarray, np.ndarray]:
    """``clip_quads_near`` and the number of vertices of each clipped polygon (K,)."""
    p, q = quads, quads[:, [1, 2, 3, 0]]
    pin, qin = p[..., 2] >= near, q[..., 2] >= near
    cross = pin != qin
    t = ((near - p[..., 2]) / np.where(cross, q[..., 2] - p[..., 2], 1.0))[..., None]
    slots = np.stack([p, p + t * (q - p)], axis=2).reshape(-1, 3)  # (K * 8, 3)
    valid = np.stack([pin, cross], axis=2).reshape(len(quads), 8)
    count = np.count_nonzero(valid, axis=1)
    # the valid slots in order, then the last valid one repeated up to five
    pos = np.flatnonzero(valid)
    first = np.cumsum(count) - count
    take = np.minimum(np.arange(5), count[:, None] - 1) + first[:, None]
    return slots[pos[take]], count


def clip_near(pts: np.ndarray, near: float = NEAR) -> np.ndarray:
    """Clip a polygon in camera coordinates (k, 3) to z >= ``near`` (Sutherland-Hodgman)."""
    out = []
    k = len(pts)
    for i in range(k):
        p, q = pts[i], pts[(i + 1) % k]
        pin, qin = p[2] >= near, q[2] >= near
        if pin:
            out.append(p)
        if pin != qin:
            t = (near - p[2]) / (q[2] - p[2])
            out.append(p + t * (q - p))
    return np.array(out).reshape(-1, 3)
