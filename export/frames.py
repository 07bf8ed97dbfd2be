"""Validation frames for parity, calibration and int8, read through the training part's reader.

``sncm.training.reader.CILIndex`` (numpy + h5py, recursive, validated, names bad files) does the
reading; export only picks which frames (evenly spaced over the whole folder, since consecutive
frames at 10 Hz are near-duplicates) and holds them as plain arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sncm.commands import N_COMMANDS
from sncm.frame import STEER
from sncm.training.reader import CILIndex


@dataclass(frozen=True)
class ValidationFrames:
    """Frames with their speed (m/s), branch index and expert steer; all arrays share length N."""

    images: np.ndarray  # (N, 88, 200, 3) uint8
    speeds: np.ndarray  # (N, 1) float32 [m/s]
    commands: np.ndarray  # (N,) int64 branch index (CIL code - 2; REACH_GOAL -> follow_lane)
    steer: np.ndarray  # (N,) float32 expert steer, column 0
    files: int  # how many files the folder holds
    clamped_speeds: int  # speeds outside [0, 90] km/h in the folder, clamped on read

    def __len__(self) -> int:
        return int(self.images.shape[0])

    def per_command(self) -> list[int]:
        """Frame count per branch index."""
        return np.bincount(self.commands, minlength=N_COMMANDS).tolist()


def read_validation_frames(data_dir: str | Path, max_frames: int = 2000) -> ValidationFrames:
    """Up to ``max_frames`` frames spread evenly over every ``data_*.h5`` under ``data_dir``.

    ``DatasetError`` (from the reader) names a missing folder or a bad file.
    """
    index = CILIndex(data_dir)
    try:
        table = index.targets()
        picks = np.unique(np.linspace(0, len(index) - 1, num=min(max_frames, len(index))).astype(np.int64))
        images = np.stack([index.read(int(i))[0] for i in picks])
    finally:
        index.close()
    return ValidationFrames(
        images=np.ascontiguousarray(images, dtype=np.uint8),
        speeds=table.speed[picks].astype(np.float32).reshape(-1, 1),
        commands=table.command[picks].astype(np.int64),
        steer=table.action[picks, STEER].astype(np.float32),
        files=len(index.files),
        clamped_speeds=int(table.n_clamped_speed),
    )
