"""Fixtures of the training tests: small real CIL files and tiny configs (2 shared cores)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from sncm.training.config import DataConfig, TrainConfig
from sncm.training.loss import LossConfig
from sncm.training.synthetic import SyntheticSpec, write_synthetic_dataset

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def synth_train(tmp_path_factory) -> Path:
    """Two files of 64 frames with the real set's quirks (negative / >90 km/h speeds, command 0, noise)."""
    d = tmp_path_factory.mktemp("train")
    write_synthetic_dataset(d / "town1", SyntheticSpec(n_files=1, frames_per_file=64, seed=1, quirks=True))
    write_synthetic_dataset(d / "town2", SyntheticSpec(n_files=1, frames_per_file=64, seed=2, quirks=True))
    return d


@pytest.fixture(scope="session")
def synth_val(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("val")
    write_synthetic_dataset(d, SyntheticSpec(n_files=1, frames_per_file=48, seed=3))
    return d


def tiny_config(train_dir: Path, out_dir: Path, val_dir: Path | None = None, **overrides) -> TrainConfig:
    """A few steps of batch 4: seconds, not minutes."""
    fields = dict(
        steps=4,
        batch_size=4,
        log_every=2,
        val_every=0,
        ckpt_every=0,  # a checkpoint is ~40 MB with fsync: only the final one unless a test asks
        keep_checkpoints=0,
        progress=False,
        threads=1,
        precision="fp32",  # bit-exact comparisons; the bf16 path has its own tests
        loss=LossConfig(matching_weight=0.1, memory_capacity=16, memory_sample_size=8),
    )
    fields.update(overrides)
    return TrainConfig(
        data=DataConfig(train_dir=train_dir, val_dir=val_dir, val_max_frames=24), out_dir=out_dir, **fields
    )


@pytest.fixture
def make_config():
    """``make_config(train_dir, out_dir, val_dir=None, **overrides)`` -> a tiny ``TrainConfig``."""
    return tiny_config
