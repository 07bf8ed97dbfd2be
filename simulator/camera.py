"""The front camera: a pinhole rig like CARLA's CIL camera, and the renderer that draws 88x200 RGB
frames from the town texture, the sky, and the solids (vehicles, pedestrians, trees, poles,
buildings) painted far to near.

The rig never moves relative to the car, so every ground pixel's ray hits the ground at a fixed
point of the car's frame: those points, and the mip level their footprint needs, are worked out
once. A frame is then a rotation and translation of those points into the world, one gather
from the texture atlas, a haze blend, and the solids on top. Car frame: x forward, y left, z up
[m]; camera frame: x right, y down, z forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sncm.frame import (
    FRAME_HEIGHT,
    FRAME_WIDTH,
    RIG_CROP_ROWS,
    RIG_FORWARD_M,
    RIG_FOV_DEG,
    RIG_HEIGHT_M,
    RIG_PITCH_DEG,
    RIG_SOURCE_HEIGHT,
    RIG_SOURCE_WIDTH,
)


@dataclass(frozen=True)
class CameraRig:
    """A camera of ``source_width`` x ``source_height`` px with horizontal ``fov_deg``, whose rows
    ``crop_top:crop_bottom`` are resized to ``out_height`` x ``out_width`` — rendered directly at
    the output size. Defaults are CIL's CARLA rig: 800x600, FOV 100 deg, 2.0 m ahead of the car's
    centre, 1.4 m up, pitched 15 deg down, rows 115:510 kept."""

    fov_deg: float = RIG_FOV_DEG
    height: float = RIG_HEIGHT_M  # [m] above the ground
    pitch_deg: float = RIG_PITCH_DEG  # negative looks down
    yaw_deg: float = 0.0  # positive looks left
    forward: float = RIG_FORWARD_M  # [m] ahead of the car's centre
    lateral: float = 0.0  # [m] left of the car's centre
    source_width: int = RIG_SOURCE_WIDTH
    source_height: int = RIG_SOURCE_HEIGHT
    crop_top: int = RIG_CROP_ROWS[0]
    crop_bottom: int = RIG_CROP_ROWS[1]
    out_height: int = FRAME_HEIGHT
    out_width: int = FRAME_WIDTH

    def __post_init__(self) -> None:
        if not 10.0 <= self.fov_deg <= 170.0:
            raise ValueError(f"CameraRig.fov_deg must be in [10, 170], got {self.fov_deg}")
        if self.height <= 0:
            raise ValueError(f"CameraRig.height must be > 0 m, got {self.height}")
        if not -80.0 <= self.pitch_deg <= 30.0:
            raise ValueError(f"CameraRig.pitch_deg must be in [-80, 30], got {self.pitch_deg}")
        if not 0 <= self.crop_top < self.crop_bottom <= self.source_height:
            raise ValueError(
                f"CameraRig crop rows {self.crop_top}:{self.crop_bottom} must lie in 0:{self.source_height}"
            )
        if self.out_height <= 0 or self.out_width <= 0:
            raise ValueError("CameraRig output size must be positive")

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in output pixels; pixel (r, c) has its centre at (c + 0.5, r + 0.5)."""
        f = self.source_width / (2 * math.tan(math.radians(self.fov_deg) / 2))
        sx = self.source_width / self.out_width
        sy = (self.crop_bottom - self.crop_top) / self.out_height
        return f / sx, f / sy, self.source_width / 2 / sx, (self.source_height / 2 - self.crop_top) / sy

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, down, forward) unit vectors of the camera in the car frame."""
        p, y = math.radians(self.pitch_deg), math.radians(self.yaw_deg)
        fwd = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), math.sin(p)])
        right = np.array([math.sin(y), -math.cos(y), 0.0])
        return right, np.cross(fwd, right), fwd

    @property
    def origin(self) -> np.ndarray:
        return np.array([self.forward, self.lateral, self.height])

    def rays(self) -> np.ndarray:
        """(H, W, 3) direction of each output pixel's ray in the car frame (not normalised)."""
        fx, fy, cx, cy = self.intrinsics
        u = (np.arange(self.out_width) + 0.5 - cx) / fx
        v = (np.arange(self.out_height) + 0.5 - cy) / fy
        right, down, fwd = self.axes()
        return u[None, :, None] * right + v[:, None, None] * down + fwd

    @property
    def horizon_row(self) -> float:
        """Row coordinate (0 = top edge) where the horizon crosses the image (no roll, so level)."""
        fx, fy, cx, cy = self.intrinsics
        return cy + fy * math.tan(math.radians(self.pitch_deg))

    def to_camera(self, pts: np.ndarray) -> np.ndarray:
        """Car-frame points (..., 3) [m] -> camera-frame (..., 3) [m]."""
        right, down, fwd = self.axes()
        rot = np.stack([right, down, fwd])  # (3, 3)
        return (pts - self.origin) @ rot.T

    def project(self, pts_car: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Car-frame points (N, 3) -> (u, v) output pixel coordinates and depth [m] along the axis."""
        cam = self.to_camera(pts_car)
        fx, fy, cx, cy = self.intrinsics
        z = cam[..., 2]
        safe = np.where(np.abs(z) < 1e-6, 1e-6, z)
        return cx + fx * cam[..., 0] / safe, cy + fy * cam[..., 1] / safe, z


@dataclass(frozen=True)
class GroundRays:
    """Where each ground pixel's ray meets the ground, in the car frame, for one rig."""

    pixels: np.ndarray  # (G,) flat index into the (H*W) frame
    x: np.ndarray  # (G,) [m] forward of the car's centre
    y: np.ndarray  # (G,) [m] left
    distance: np.ndarray  # (G,) [m] from the camera
    footprint: np.ndarray  # (G,) [m] ground length one pixel covers
    sky: np.ndarray  # (S,) flat indices looking above the horizon
    far: np.ndarray  # (F,) flat indices hitting ground beyond ``max_distance``


def ground_rays(rig: CameraRig, max_distance: float = 250.0) -> GroundRays:
    """Intersect every output pixel's ray with the ground plane z = 0."""
    d = rig.rays()  # (H, W, 3)
    o = rig.origin
    dz = d[..., 2]
    t = np.where(dz < -1e-9, -o[2] / np.where(dz < -1e-9, dz, -1.0), np.inf)
    hit = o + t[..., None] * d
    dist = np.where(np.isfinite(t), t * np.linalg.norm(d, axis=-1), np.inf)
    foot = np.maximum(_step_length(hit, axis=0), _step_length(hit, axis=1))  # (H, W) [m]
    flat_dist = dist.ravel()
    ground = np.flatnonzero(flat_dist <= max_distance)
    return GroundRays(
        pixels=ground,
        x=hit[..., 0].ravel()[ground],
        y=hit[..., 1].ravel()[ground],
        distance=flat_dist[ground],
        footprint=foot.ravel()[ground],
        sky=np.flatnonzero(~np.isfinite(flat_dist)),
        far=np.flatnonzero(np.isfinite(flat_dist) & (flat_dist > max_distance)),
    )


def _step_length(hit: np.ndarray, axis: int) -> np.ndarray:
    """Distance between the hit points of neighbouring pixels along ``axis`` (last one repeated)."""
    with np.errstate(invalid="ignore"):  # rays above the horizon hit at infinity
        step = np.diff(hit[..., :2], axis=axis)
    step = np.concatenate([step, np.take(step, [-1], axis=axis)], axis=axis)
    with np.errstate(invalid="ignore"):
        length = np.hypot(step[..., 0], step[..., 1])
    return np.nan_to_num(length, nan=np.inf, posinf=np.inf)
