"""The torch ``Dataset`` over a folder of CIL files (recursive), read lazily.

Public API (the export and simulator parts import it; keep these names stable):

- ``CILDataset(root, augment=None, skip_bad_files=False, max_open_files=32)``: ``len`` = frames,
  ``ds[i]`` or ``ds[(i, seed)]`` -> a dict of tensors:
  ``image`` (88, 200, 3) uint8 HWC, ``speed`` (1,) float32 m/s (clamped to [0, 25]),
  ``command`` () int64 branch index (CIL 0 -> follow_lane), ``action`` (3,) float32 expert
  steer, throttle, brake (columns 0-2; never the noise columns 5-7). With ``augment`` the frame
  is perturbed with a generator seeded by ``seed`` (or by ``i`` for a plain index).
  ``ds.targets()`` -> ``TargetsTable`` (all targets, no frames); ``ds.summary()`` counts;
  ``ds.skipped`` -> files left out with ``skip_bad_files``.
- ``make_loader(ds, sampler, num_workers)``: a DataLoader whose order is the sampler's alone;
  ``collate`` is its batch function (any DataLoader over ``CILDataset`` may use it).
- ``IMAGE``, ``SPEED``, ``COMMAND``, ``ACTION``: the batch keys.
- From ``sncm.training.reader`` (numpy only): ``CILIndex``, ``TargetsTable``,
  ``read_steer_by_command``, ``find_cil_files``.

The DataLoader collates a batch into image (B, 88, 200, 3) uint8, speed (B, 1), command (B,),
action (B, 3).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from sncm.frame import INPUT_IMAGE, INPUT_SPEED, OUTPUT_ACTION
from sncm.training.augment import AugmentConfig, augment
from sncm.training.reader import (
    DEFAULT_MAX_OPEN_FILES,
    CILIndex,
    TargetsTable,
    decode_targets,
    find_cil_files,
    read_steer_by_command,
)
from sncm.training.sampling import StepBatchSampler

__all__ = [
    "ACTION",
    "COMMAND",
    "IMAGE",
    "SPEED",
    "CILDataset",
    "CILIndex",
    "TargetsTable",
    "collate",
    "find_cil_files",
    "make_loader",
    "read_steer_by_command",
]

IMAGE = INPUT_IMAGE  # "image": the bundle's input names double as batch keys
SPEED = INPUT_SPEED  # "speed"
COMMAND = "command"
ACTION = OUTPUT_ACTION  # "action"

SampleKey = int | tuple[int, int]


class CILDataset(Dataset):
    """Frames, speeds, commands and expert actions of every ``data_*.h5`` under ``root``."""

    def __init__(
        self,
        root: str | Path,
        *,
        augment: AugmentConfig | None = None,
        skip_bad_files: bool = False,
        max_open_files: int = DEFAULT_MAX_OPEN_FILES,
    ) -> None:
        self.index = CILIndex(root, skip_bad_files=skip_bad_files, max_open_files=max_open_files)
        self.augment = augment

    @property
    def root(self) -> Path:
        return self.index.root

    @property
    def files(self) -> list[Path]:
        return self.index.files

    @property
    def skipped(self):
        return self.index.skipped

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, key: SampleKey) -> dict[str, torch.Tensor]:
        i, seed = (key, key) if isinstance(key, int | np.integer) else key
        i = int(i)
        rgb, row = self.index.read(i)
        speed, command, action, _ = decode_targets(row, self.index.where(i))
        if self.augment is not None:
            rgb = augment(rgb, np.random.default_rng(int(seed)), self.augment)
        return {
            IMAGE: torch.from_numpy(np.ascontiguousarray(rgb)),  # (88, 200, 3) uint8
            SPEED: torch.from_numpy(speed),  # (1,) float32 m/s
            COMMAND: torch.tensor(int(command[0]), dtype=torch.int64),
            ACTION: torch.from_numpy(action[0]),  # (3,) float32
        }

    def targets(self) -> TargetsTable:
        """Every frame's speed, command, action and noise flag; reads targets only (cached)."""
        return self.index.targets()

    def summary(self) -> dict[str, int]:
        """Frames, frames per command, clamped speeds, REACH_GOAL rows, noise frames, skipped files."""
        return {**self.targets().summary(), "files": len(self.files), "skipped_files": len(self.skipped)}

    def close(self) -> None:
        self.index.close()


def collate(samples: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Stack samples into a batch with numpy.

    ``torch.stack`` of uint8 frames runs multi-threaded and, on a loaded machine, took ~0.7 s for
    one batch of 64 (threads waiting on each other); ``np.stack`` takes ~1 ms.
    """
    return {k: torch.from_numpy(np.stack([s[k].numpy() for s in samples])) for k in samples[0]}


def make_loader(dataset: CILDataset, sampler: StepBatchSampler, num_workers: int = 0) -> DataLoader:
    """A DataLoader over ``sampler``'s batches; workers open their own HDF5 handles.

    The loader gets its own generator so creating it never draws from torch's global RNG (which
    would make a resumed run's dropout differ from an uninterrupted one).
    """
    return DataLoader(
        dataset,
        batch_sampler=sampler,
        num_workers=num_workers,
        collate_fn=collate,
        generator=torch.Generator().manual_seed(sampler.seed),
        persistent_workers=False,
        prefetch_factor=4 if num_workers else None,
    )
