"""Typed training configs, validated on construction, and the named presets (``default``, ``tiny``).

The resolved ``TrainConfig`` is saved (``to_dict()``, JSON-safe) in every checkpoint and in
``RUN/config.json``; ``TrainConfig.from_dict`` reads it back.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sncm.training.augment import AugmentConfig
from sncm.training.loss import LossConfig
from sncm.training.model import ModelConfig

CIL_LR_DECAY_EVERY = 50_000  # [steps] CIL halved its learning rate this often
PRECISIONS = ("auto", "fp32", "bf16", "fp16")


@dataclass(frozen=True)
class DataConfig:
    """Where the CIL files are and how they are read."""

    train_dir: Path
    val_dir: Path | None = None  # held-out folder; None = no validation
    extra_dirs: tuple[Path, ...] = ()  # more training folders, read after train_dir (DAgger rounds)
    num_workers: int = 0  # DataLoader worker processes (each opens its own HDF5 handles)
    balanced: bool = False  # CIL: equal counts per command in every batch
    augment: AugmentConfig | None = None  # CIL's image augmentations; None = off
    skip_bad_files: bool = False  # skip (and count) unreadable files instead of failing
    val_max_frames: int = 2000  # validation reads at most this many frames, evenly spaced
    val_batch_size: int = 128

    def __post_init__(self) -> None:
        object.__setattr__(self, "train_dir", Path(self.train_dir))
        object.__setattr__(self, "extra_dirs", tuple(Path(d) for d in self.extra_dirs))
        if self.val_dir is not None:
            object.__setattr__(self, "val_dir", Path(self.val_dir))
        if self.num_workers < 0:
            raise ValueError(f"DataConfig.num_workers must be >= 0, got {self.num_workers}")
        if self.val_max_frames < 1 or self.val_batch_size < 1:
            raise ValueError(
                f"DataConfig.val_max_frames and val_batch_size must be >= 1, got {self.val_max_frames}, {self.val_batch_size}"
            )


@dataclass(frozen=True)
class OptimConfig:
    """Adam and CIL's step decay of the learning rate."""

    lr: float = 1e-4  # seed sec. 4.1
    betas: tuple[float, float] = (0.9, 0.999)  # the seed does not state them: torch's defaults
    weight_decay: float = 0.0
    lr_decay_every: int = 0  # [steps] multiply lr by lr_decay_factor every N steps; 0 = off (CIL: 50 000)
    lr_decay_factor: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        if not self.lr > 0:
            raise ValueError(f"OptimConfig.lr must be > 0, got {self.lr}")
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            raise ValueError(f"OptimConfig.betas must be two numbers in [0, 1), got {self.betas}")
        if self.weight_decay < 0:
            raise ValueError(f"OptimConfig.weight_decay must be >= 0, got {self.weight_decay}")
        if self.lr_decay_every < 0:
            raise ValueError(f"OptimConfig.lr_decay_every must be >= 0, got {self.lr_decay_every}")
        if not 0 < self.lr_decay_factor <= 1:
            raise ValueError(f"OptimConfig.lr_decay_factor must be in (0, 1], got {self.lr_decay_factor}")

    def lr_at(self, step: int) -> float:
        """Learning rate for the update that follows ``step`` completed steps."""
        if not self.lr_decay_every:
            return self.lr
        return self.lr * self.lr_decay_factor ** (step // self.lr_decay_every)


@dataclass(frozen=True)
class TrainConfig:
    """One training run. ``steps`` counts optimizer updates; ``batch_size`` is per process."""

    data: DataConfig
    out_dir: Path
    steps: int = 100_000
    batch_size: int = 64  # seed sec. 4.1; under torchrun each rank takes this many
    seed: int = 0
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    priors_file: Path | None = None  # .npy / .json; None = from the training set
    prior_pseudo_count: float = 1e-3
    log_every: int = 50  # [steps] train metrics to CSV / TensorBoard
    val_every: int = 2000  # [steps] 0 = only at the end
    ckpt_every: int = 2000  # [steps] a checkpoint is also written at the end
    keep_checkpoints: int = 3  # newest N kept; 0 = keep all
    # steps at which a checkpoint is also written and never pruned (a learning curve's points)
    keep_steps: tuple[int, ...] = ()
    resume: bool = False  # continue from the newest checkpoint in out_dir
    # a fresh out_dir starts from this checkpoint of another run (its weights, optimizer, step, priors)
    init_from: Path | None = None
    progress: bool = True  # tqdm bar on rank 0
    device: str = "cpu"  # "cpu" or "cuda" (CUDA untested on the CPU-only build machines)
    threads: int = 0  # torch intra-op threads; 0 = torch's default
    max_minutes: float = 0.0  # wall-clock budget of the training loop (summed over resumes); 0 = none
    precision: str = (
        "auto"  # "fp32", "bf16" (autocast for the model; loss, histogram, optimizer fp32) or "auto"
    )
    sync_batchnorm: bool = False  # under DDP: SyncBatchNorm (normalise over the global batch)
    channels_last: bool = False  # memory format of the conv input (CUDA: faster with autocast)

    def __post_init__(self) -> None:
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        if self.init_from is not None:
            object.__setattr__(self, "init_from", Path(self.init_from))
        if self.priors_file is not None:
            object.__setattr__(self, "priors_file", Path(self.priors_file))
        for name in ("steps", "batch_size", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("val_every", "ckpt_every", "keep_checkpoints", "threads", "seed"):
            if getattr(self, name) < 0:
                raise ValueError(f"TrainConfig.{name} must be >= 0, got {getattr(self, name)}")
        object.__setattr__(self, "keep_steps", tuple(sorted({int(k) for k in self.keep_steps})))
        if any(k < 1 for k in self.keep_steps):
            raise ValueError(f"TrainConfig.keep_steps must be steps >= 1, got {self.keep_steps}")
        if self.max_minutes < 0:
            raise ValueError(f"TrainConfig.max_minutes must be >= 0, got {self.max_minutes}")
        if self.prior_pseudo_count < 0:
            raise ValueError(f"TrainConfig.prior_pseudo_count must be >= 0, got {self.prior_pseudo_count}")
        if self.device not in ("cpu", "cuda"):
            raise ValueError(f"TrainConfig.device must be 'cpu' or 'cuda', got {self.device!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(
                f"TrainConfig.precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}"
            )

    def replace(self, **changes: Any) -> TrainConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-safe dict (paths as strings, tuples as lists): what checkpoints store."""
        return _plain(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        d = dict(d)
        data = dict(d.pop("data"))
        if data.get("augment") is not None:
            data["augment"] = AugmentConfig(
                **{k: tuple(v) if isinstance(v, list) else v for k, v in data["augment"].items()}
            )
        return cls(
            data=DataConfig(**data),
            model=ModelConfig.from_dict(d.pop("model")),
            loss=LossConfig(**d.pop("loss")),
            optim=OptimConfig(**d.pop("optim")),
            **d,
        )


# Fields that change what a run computes: a resumed run must agree on all of them.
RESUME_MUST_MATCH = (
    "batch_size",
    "seed",
    "model",
    "loss",
    "optim",
    "data.balanced",
    "data.augment",
    "prior_pseudo_count",
    "precision",
    "sync_batchnorm",
)


def resume_mismatches(saved: dict[str, Any], now: TrainConfig) -> list[str]:
    """Names of the ``RESUME_MUST_MATCH`` fields where ``now`` differs from a checkpoint's config."""
    cur = now.to_dict()
    out = []
    for name in RESUME_MUST_MATCH:
        a, b = saved, cur
        for part in name.split("."):
            a, b = (a or {}).get(part), (b or {}).get(part)
        if a != b:
            out.append(f"{name}: checkpoint {a!r}, now {b!r}")
    return out


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    return x


_PRESETS: dict[str, dict[str, Any]] = {
    # The seed's settings (batch 64, Adam lr 1e-4, memory units of 1000) with CIL's recipe on:
    # command-balanced batches, CIL's augmentations, CIL's per-layer dropout (ModelConfig's defaults),
    # CIL's speed head and a step decay of the learning rate (halved every 50 000 steps as CIL; shorter runs pass
    # --lr-decay-every). bf16 autocast where the hardware has it.
    "default": {
        "data": {"balanced": True, "augment": AugmentConfig()},
        "optim": OptimConfig(lr_decay_every=CIL_LR_DECAY_EVERY),
        "precision": "auto",
        # CIL's speed-prediction head: chosen on validation data (benchmarks/results/recipe/README.md,
        # "Recipe options"): lower eval-mode D_B on every command, action MSE within 1 %.
        "model": ModelConfig(speed_head=True),
    },
    # About a minute on 2 CPU cores: small batches, few steps, frequent logs. Tests and the demo use it.
    "tiny": {
        "steps": 200,
        "batch_size": 16,
        "log_every": 10,
        "val_every": 100,
        "ckpt_every": 100,
        "optim": OptimConfig(lr=3e-4),
        "loss": LossConfig(memory_capacity=200, memory_sample_size=32),
        # One thread: on a loaded 2-core machine two torch threads wait on each other (200 steps took
        # 4.5 min with 2 threads, 32 s with 1, same machine and load; training/README.md).
        "threads": 1,
        # fp32: the tests compare runs bit for bit and against hand-computed values.
        "precision": "fp32",
    },
}
PRESET_NAMES = tuple(_PRESETS)


def preset(name: str, *, data: DataConfig, out_dir: str | Path, **overrides: Any) -> TrainConfig:
    """A named preset (``default`` = the seed's settings, ``tiny``), then ``overrides`` on top."""
    if name not in _PRESETS:
        raise ValueError(f"unknown preset {name!r}: expected one of {', '.join(PRESET_NAMES)}")
    data_changes = _PRESETS[name].get("data", {})
    fields = {k: v for k, v in _PRESETS[name].items() if k != "data"}
    return TrainConfig(
        data=dataclasses.replace(data, **data_changes), out_dir=Path(out_dir), **{**fields, **overrides}
    )
