"""The CIL HDF5 dataset format (Codevilla et al. 2018), as training reads it and the simulator writes it.

Files ``data_XXXXX.h5`` hold ``rgb`` (200, 88, 200, 3) uint8 and ``targets`` (200, 28) float32.
Only the column map and a thin writer/validator live here; the torch reader is in
``sncm.training.data``. h5py is imported lazily so ``sncm`` itself needs only numpy and pydantic.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sncm.errors import DatasetError
from sncm.frame import FRAME_SHAPE

FRAMES_PER_FILE = 200
N_TARGETS = 28
FILE_GLOB = "data_*.h5"
RGB_KEY = "rgb"
TARGETS_KEY = "targets"

# targets columns
STEER = 0
GAS = 1
BRAKE = 2
HAND_BRAKE = 3
REVERSE = 4
STEER_NOISE = 5
GAS_NOISE = 6
BRAKE_NOISE = 7
POSITION_X = 8
POSITION_Y = 9
SPEED_KMH = 10  # km/h in the file; m/s everywhere else
COLLISION_OTHER = 11
COLLISION_PEDESTRIAN = 12
COLLISION_CAR = 13
OPPOSITE_LANE = 14
SIDEWALK = 15
ACCEL_X = 16
ACCEL_Y = 17
ACCEL_Z = 18
PLATFORM_TIME = 19
GAME_TIME = 20
ORIENT_X = 21
ORIENT_Y = 22
ORIENT_Z = 23
COMMAND = 24  # high-level command, CIL code (0, 2, 3, 4, 5)
NOISE_FLAG = 25
CAMERA = 26
CAMERA_YAW = 27

EXPERT_ACTION = (STEER, GAS, BRAKE)  # what the policy learns; never the noise columns 5-7
NOISY_ACTION = (STEER_NOISE, GAS_NOISE, BRAKE_NOISE)


def file_name(index: int) -> str:
    """``data_00042.h5`` for index 42, as the CIL dataset names its files."""
    return f"data_{index:05d}.h5"


def write_cil_file(
    path: str | Path, rgb: np.ndarray, targets: np.ndarray, *, allow_short: bool = False
) -> Path:
    """Write one CIL file atomically (temp file + rename).

    ``rgb`` is (N, 88, 200, 3) uint8 and ``targets`` (N, 28) float32 with N = 200, or N <= 200 when
    ``allow_short`` (the last file of a recording).
    """
    import h5py

    rgb = np.asarray(rgb)
    targets = np.asarray(targets, dtype=np.float32)
    n = rgb.shape[0]
    if rgb.shape[1:] != FRAME_SHAPE or rgb.dtype != np.uint8:
        raise DatasetError(
            f"rgb must be (N, {FRAME_SHAPE}) uint8, got {rgb.shape} {rgb.dtype}", where=str(path)
        )
    if targets.shape != (n, N_TARGETS):
        raise DatasetError(f"targets must be ({n}, {N_TARGETS}), got {targets.shape}", where=str(path))
    if n != FRAMES_PER_FILE and not (allow_short and 0 < n < FRAMES_PER_FILE):
        raise DatasetError(f"a CIL file holds {FRAMES_PER_FILE} frames, got {n}", where=str(path))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with h5py.File(tmp, "w") as f:
        f.create_dataset(RGB_KEY, data=rgb, dtype=np.uint8)
        f.create_dataset(TARGETS_KEY, data=targets, dtype=np.float32)
    tmp.replace(path)
    return path
