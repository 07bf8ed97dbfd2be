"""Checkpoints: one ``.pt`` file per save, written atomically, loadable with ``weights_only=True``.

``Checkpoint`` is the typed view every reader uses (the trainer builds it, export and the tests read
it); ``to_dict`` is what the file holds: ``format`` = "sncm-checkpoint", ``version`` = 1,
``model`` (state dict), ``model_config`` (ModelConfig as dict), ``priors`` (float64 tensor (4, 200),
rows follow_lane, left, right, straight; each sums to 1), ``step`` (int), ``config`` (the resolved
``TrainConfig`` as a plain dict), and when the trainer wrote it ``memory`` (the four memory units'
contents), ``optimizer``, ``rng``, ``metrics``, plus run bookkeeping (``EXTRA_KEYS``). Only plain
types and tensors, so ``torch.load(weights_only=True)`` reads it.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from sncm.errors import CheckpointError
from sncm.training.config import TrainConfig
from sncm.training.model import ModelConfig, SNCMPolicy

CHECKPOINT_FORMAT = "sncm-checkpoint"
CHECKPOINT_VERSION = 1
REQUIRED_KEYS = ("format", "version", "model", "model_config", "priors", "step", "config")
CHECKPOINT_DIR = "checkpoints"  # inside a run folder: checkpoints/step_0000200.pt, ...
_STEP_PREFIX, _STEP_SUFFIX = "step_", ".pt"
DEFAULT_MEMORY_CAPACITY = 1000  # the seed's, for a checkpoint that records none
# Run bookkeeping the trainer adds (kept as they are; none is needed to rebuild the policy).
EXTRA_KEYS = (
    "train_window",
    "data_summary",
    "world_size",
    "precision",
    "best",
    "train_seconds",
    "stopped_by_budget",
    "scaler",
)


@dataclass
class Checkpoint:
    """A checkpoint, typed. ``config`` is the resolved training config (``None`` only for a checkpoint
    made outside the trainer, which must then say its memory capacity in ``memory``)."""

    model: dict[str, torch.Tensor]
    model_config: ModelConfig
    priors: torch.Tensor  # float64 (4, 200)
    step: int
    config: TrainConfig | None = None
    memory: dict | None = None  # {"capacity", "units": {command: values}}
    optimizer: dict | None = None
    rng: dict | None = None
    metrics: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)  # EXTRA_KEYS

    @property
    def memory_capacity(self) -> int:
        """N of the memory units: the training config's, else the memory state's, else the seed's 1000."""
        if self.config is not None:
            return int(self.config.loss.memory_capacity)
        if self.memory and "capacity" in self.memory:
            return int(self.memory["capacity"])
        return DEFAULT_MEMORY_CAPACITY

    @property
    def val_metrics(self) -> dict:
        return dict(self.metrics.get("val", {}))

    def build_model(self) -> SNCMPolicy:
        """The policy with these weights, in eval mode."""
        model = SNCMPolicy(self.model_config)
        model.load_state_dict(self.model)
        return model.eval()

    def to_dict(self) -> dict[str, Any]:
        """The file's payload (plain types and tensors)."""
        d = {
            "model": self.model,
            "model_config": self.model_config.to_dict(),
            "priors": self.priors,
            "step": int(self.step),
            "config": self.config.to_dict() if self.config is not None else None,
            "metrics": self.metrics,
        }
        for key in ("memory", "optimizer", "rng"):
            if getattr(self, key) is not None:
                d[key] = getattr(self, key)
        return {**d, **self.extra}

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "checkpoint") -> Checkpoint:
        """From a file's payload; ``CheckpointError`` (naming ``where``) for a missing or malformed field."""
        missing = [k for k in REQUIRED_KEYS if k not in d and k not in ("format", "version")]
        if missing:
            raise CheckpointError(f"checkpoint lacks {missing}", where=where)
        try:
            model_config = ModelConfig.from_dict(d["model_config"])
            config = TrainConfig.from_dict(d["config"]) if d["config"] is not None else None
        except (TypeError, ValueError, KeyError) as exc:
            raise CheckpointError(
                f"checkpoint's model_config or config is malformed: {exc}", where=where
            ) from None
        if not isinstance(d["priors"], torch.Tensor) or tuple(d["priors"].shape) != (4, 200):
            raise CheckpointError("checkpoint's priors must be a (4, 200) tensor", where=where)
        return cls(
            model=d["model"],
            model_config=model_config,
            priors=d["priors"].to(torch.float64),
            step=int(d["step"]),
            config=config,
            memory=d.get("memory"),
            optimizer=d.get("optimizer"),
            rng=d.get("rng"),
            metrics=dict(d.get("metrics") or {}),
            extra={k: d[k] for k in EXTRA_KEYS if k in d},
        )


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
        raise CheckpointError(
            f"no checkpoints ({CHECKPOINT_DIR}/{_STEP_PREFIX}*{_STEP_SUFFIX})", where=str(run_dir)
        )
    return found[-1][1]


def save_checkpoint(path: str | Path, payload: Checkpoint | dict[str, Any]) -> Path:
    """Write a ``Checkpoint`` (or its payload dict) to ``path`` atomically: a temp file in the same
    folder, fsync, rename."""
    path = Path(path)
    if isinstance(payload, Checkpoint):
        payload = payload.to_dict()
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


def load_checkpoint(path: str | Path, map_location: str = "cpu") -> Checkpoint:
    """Load and check a checkpoint; ``CheckpointError`` says what is wrong with which file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError("checkpoint file not found", where=str(path))
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, OSError) as exc:
        raise CheckpointError(
            f"cannot read checkpoint (truncated or not a torch file): {exc}", where=str(path)
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError("not an sncm checkpoint (missing format marker)", where=str(path))
    if ckpt.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"unsupported checkpoint version {ckpt.get('version')!r}", where=str(path))
    missing = [k for k in REQUIRED_KEYS if k not in ckpt]
    if missing:
        raise CheckpointError(f"checkpoint lacks {missing}", where=str(path))
    return Checkpoint.from_dict(ckpt, where=str(path))


def model_from_checkpoint(ckpt: Checkpoint) -> SNCMPolicy:
    """Rebuild the policy from a loaded checkpoint, in eval mode."""
    return ckpt.build_model()
