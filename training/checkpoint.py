"""Checkpoints: one ``.pt`` file per save, written atomically, loadable with ``weights_only=True``.

Contract (export reads it): a dict with
  ``format`` = "sncm-checkpoint", ``version`` = 1,
  ``model`` (state dict), ``model_config`` (ModelConfig as dict),
  ``priors`` (float64 tensor (4, 200), rows follow_lane, left, right, straight; each sums to 1),
  ``memory`` (the four memory units' contents), ``config`` (resolved training config as plain dict),
  ``step`` (int), ``optimizer`` (state dict), ``rng`` (RNG states), ``metrics`` (plain dict),
  plus anything else the trainer adds (plain types and tensors only).
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from sncm.errors import CheckpointError
from sncm.training.model import ModelConfig, SNCMPolicy

CHECKPOINT_FORMAT = "sncm-checkpoint"
CHECKPOINT_VERSION = 1
REQUIRED_KEYS = ("format", "version", "model", "model_config", "priors", "step", "config")
CHECKPOINT_DIR = "checkpoints"  # inside a run folder: checkpoints/step_0000200.pt, ...
_STEP_PREFIX, _STEP_SUFFIX = "step_", ".pt"


def checkpoint_path(run_dir: str | Path, step: int) -> Path:
    """Where the trainer writes the checkpoint of ``step``: ``RUN/checkpoints/step_0000200.pt``."""
    return Path(run_dir) / CHECKPOINT_DIR / f"{_STEP_PREFIX}{step:07d}{_STEP_SUFFIX}"


BEST_NAME = "best.pt"  # checkpoints/best.pt: the lowest validation action MSE so far (never pruned)


def best_checkpoint_path(run_dir: str | Path) -> Path:
    return Path(run_dir) / CHECKPOINT_DIR / BEST_NAME


def best_or_latest(run_dir: str | Path) -> Path:
    """``checkpoints/best.pt`` of a run folder where there is one, else its newest checkpoint."""
    best = best_checkpoint_path(run_dir)
    return best if Path(run_dir).is_dir() and best.is_file() else latest_checkpoint(run_dir)


def list_checkpoints(run_dir: str | Path) -> list[tuple[int, Path]]:
    """(step, path) of every checkpoint in a run folder, oldest first (temp files ignored)."""
    found = []
    for p in (Path(run_dir) / CHECKPOINT_DIR).glob(f"{_STEP_PREFIX}*{_STEP_SUFFIX}"):
        digits = p.name[len(_STEP_PREFIX) : -len(_STEP_SUFFIX)]
        if digits.isdigit():
            found.append((int(digits), p))
    return sorted(found)


def latest_checkpoint(run_dir: str | Path) -> Path:
    """The newest checkpoint of a run folder (or ``run_dir`` itself if it is a file)."""
    run_dir = Path(run_dir)
    if run_dir.is_file():
        return run_dir
    found = list_checkpoints(run_dir)
    if not found:
        raise CheckpointError(f"no checkpoints ({CHECKPOINT_DIR}/{_STEP_PREFIX}*{_STEP_SUFFIX})", where=str(run_dir))
    return found[-1][1]


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` to ``path`` atomically: a temp file in the same folder, fsync, rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    body = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **payload}
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            torch.save(body, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def load_checkpoint(path: str | Path, map_location: str = "cpu") -> dict[str, Any]:
    """Load and check a checkpoint; ``CheckpointError`` says what is wrong with which file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError("checkpoint file not found", where=str(path))
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, OSError) as exc:
        raise CheckpointError(f"cannot read checkpoint (truncated or not a torch file): {exc}", where=str(path)) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError("not an sncm checkpoint (missing format marker)", where=str(path))
    if ckpt.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"unsupported checkpoint version {ckpt.get('version')!r}", where=str(path))
    missing = [k for k in REQUIRED_KEYS if k not in ckpt]
    if missing:
        raise CheckpointError(f"checkpoint lacks {missing}", where=str(path))
    return ckpt


def model_from_checkpoint(ckpt: dict[str, Any]) -> SNCMPolicy:
    """Rebuild the policy from a loaded checkpoint, in eval mode."""
    model = SNCMPolicy(ModelConfig.from_dict(ckpt["model_config"]))
    model.load_state_dict(ckpt["model"])
    return model.eval()
