"""Recording demonstrations in the CIL HDF5 format (``sncm.cil``): files of 200 frames with ``rgb``
and ``targets``, every one of the 28 columns filled the way the real dataset fills them.

Units follow the dataset: speed [km/h] in column 10, times [ms], positions [m], collision
intensities [kg m/s] accumulated over the episode, lane fractions in [0, 1], orientation as the
unit forward vector, command as its CIL code. Positions and orientation are in this simulator's
world frame (x east, y north), not CARLA's left-handed one.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sncm import cil
from sncm.frame import KMH_PER_MS
from sncm.simulator.kinematics import Control

if TYPE_CHECKING:
    from sncm.simulator.world import StepInfo

CENTRE_CAMERA = 1.0  # CIL's camera id column: 1 for the centre camera, the only one here


def targets_row(
    info: StepInfo, world, expert: Control, applied: Control, noise: bool, camera_yaw_deg: float = 0.0
) -> np.ndarray:
    """The 28 CIL target values of one frame: the state in ``info`` and the controls chosen in it."""
    t = np.zeros(cil.N_TARGETS, dtype=np.float32)
    t[cil.STEER], t[cil.GAS], t[cil.BRAKE] = expert.steer, expert.throttle, expert.brake
    t[cil.STEER_NOISE], t[cil.GAS_NOISE], t[cil.BRAKE_NOISE] = applied.steer, applied.throttle, applied.brake
    t[cil.POSITION_X], t[cil.POSITION_Y] = info.position
    t[cil.SPEED_KMH] = info.speed * KMH_PER_MS
    hits = info.collision_intensity
    t[cil.COLLISION_OTHER], t[cil.COLLISION_PEDESTRIAN], t[cil.COLLISION_CAR] = (
        hits["other"],
        hits["pedestrian"],
        hits["vehicle"],
    )
    t[cil.OPPOSITE_LANE], t[cil.SIDEWALK] = info.opposite_lane, info.off_road
    t[cil.ACCEL_X], t[cil.ACCEL_Y] = world.acceleration
    t[cil.PLATFORM_TIME] = t[cil.GAME_TIME] = info.time * 1000.0  # simulated, so runs repeat exactly
    heading = info.heading
    t[cil.ORIENT_X], t[cil.ORIENT_Y] = np.cos(heading), np.sin(heading)
    t[cil.COMMAND] = info.command.cil_code
    t[cil.NOISE_FLAG] = float(noise)
    t[cil.CAMERA], t[cil.CAMERA_YAW] = CENTRE_CAMERA, camera_yaw_deg
    return t


def recording_attrs(world_config) -> dict:
    """The file attributes that say what drove: the vehicle's wheelbase [m] and steering lock [deg]
    and the control period [s] (read by the monitor side; the names are a contract), plus the
    period's jitter and the vehicle's name when it is a preset."""
    from sncm.simulator.kinematics import VEHICLES

    v = world_config.vehicle
    name = next((k for k, p in VEHICLES.items() if p == v), "custom")
    return {
        "vehicle_wheelbase_m": float(v.wheelbase),
        "vehicle_max_steer_deg": round(float(np.degrees(v.max_steer_angle)), 9),
        "control_period_s": float(world_config.dt),
        "control_period_jitter": float(world_config.dt_jitter),
        "vehicle": name,
    }


class CILWriter:
    """Buffers frames and writes ``data_XXXXX.h5`` files of exactly 200 frames as they fill;
    ``close`` writes what is left as one shorter file."""

    def __init__(self, out_dir: str | Path, first_index: int = 0, attrs: dict | None = None) -> None:
        """``attrs``: HDF5 file attributes written into every file (``recording_attrs``)."""
        self.out_dir = Path(out_dir)
        self.attrs = dict(attrs or {})
        self.index = first_index
        self._rgb: list[np.ndarray] = []
        self._targets: list[np.ndarray] = []
        self.paths: list[Path] = []
        self.frames = 0

    def add(self, rgb: np.ndarray, targets: np.ndarray) -> None:
        """Add frames: ``rgb`` (N, 88, 200, 3) uint8 and ``targets`` (N, 28), or single ones."""
        rgb, targets = np.asarray(rgb), np.asarray(targets, dtype=np.float32)
        if rgb.ndim == 3:
            rgb, targets = rgb[None], targets[None]
        self._rgb.append(rgb)
        self._targets.append(targets)
        self.frames += len(rgb)
        if sum(len(r) for r in self._rgb) >= cil.FRAMES_PER_FILE:
            self._flush(final=False)

    def _flush(self, final: bool) -> None:
        rgb = np.concatenate(self._rgb) if self._rgb else np.zeros((0, 88, 200, 3), np.uint8)
        tg = np.concatenate(self._targets) if self._targets else np.zeros((0, cil.N_TARGETS), np.float32)
        n = cil.FRAMES_PER_FILE
        while len(rgb) >= n or (final and len(rgb)):
            k = min(n, len(rgb))
            path = self.out_dir / cil.file_name(self.index)
            self.paths.append(cil.write_cil_file(path, rgb[:k], tg[:k], allow_short=k < n))
            if self.attrs:
                import h5py

                with h5py.File(self.paths[-1], "a") as f:
                    f.attrs.update(self.attrs)
            self.index += 1
            rgb, tg = rgb[k:], tg[k:]
        self._rgb, self._targets = ([rgb], [tg]) if len(rgb) else ([], [])

    def close(self) -> list[Path]:
        """Write the remaining frames; returns every file written."""
        self._flush(final=True)
        return self.paths
