"""``sncm-train``: train an SNCM (or, with ``--matching-weight 0``, a plain CIL) policy.

    sncm-train --data DIR --val DIR --out RUN --steps N [--config tiny] [--matching-weight W]
               [--priors FILE] [--resume] [--balanced] [--augment] ...
    torchrun --nproc_per_node 2 -m sncm.training.cli --data DIR --out RUN ...   # DDP (gloo on CPU)

Options left out keep the preset's value (``--config default`` = the seed's settings and CIL's
recipe); ``--help`` shows each preset's value, read from the presets (``OPTIONS`` below). Exit status: 0 done, 2 bad arguments or input
(the message names the file or value), 130 interrupted.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import logging
import os
import sys
from pathlib import Path

from sncm.cli import ArgumentParser
from sncm.errors import SNCMError
from sncm.training.augment import AugmentConfig
from sncm.training.config import PRECISIONS, PRESET_NAMES, DataConfig, preset
from sncm.training.loss import MATCHING_PASSES


# Every option that sets a config field: (flag, field path in TrainConfig, help, argparse keywords).
# The help's default is read from the presets themselves (``(default: X)``, or one value per preset
# where they differ), so no default is written twice; argparse's own default stays None, meaning
# "not given: the preset's value".
@dataclasses.dataclass(frozen=True)
class Option:
    flag: str
    path: str | None  # "optim.lr"; None: set by hand in config_from_args
    help: str
    kwargs: dict = dataclasses.field(default_factory=dict)
    group: str = "run"


def _switch(**kw) -> dict:
    return {"action": argparse.BooleanOptionalAction, **kw}


OPTIONS: tuple[Option, ...] = (
    # data
    Option(
        "--val",
        "data.val_dir",
        "held-out folder for validation (per-branch MSE, per-command D_B)",
        {"type": Path},
        "data",
    ),
    Option("--workers", "data.num_workers", "DataLoader worker processes", {"type": int}, "data"),
    Option(
        "--balanced",
        "data.balanced",
        "CIL's command-balanced batches (equal counts per command)",
        _switch(),
        "data",
    ),
    Option(
        "--augment",
        "data.augment",
        "CIL's image augmentations (brightness, contrast, blur, noise, dropout)",
        _switch(),
        "data",
    ),
    Option(
        "--skip-bad-files",
        "data.skip_bad_files",
        "skip and count unreadable files instead of stopping",
        {"action": "store_true", "default": None},
        "data",
    ),
    Option(
        "--val-max-frames",
        "data.val_max_frames",
        "validation frames at most (evenly spaced)",
        {"type": int},
        "data",
    ),
    # run
    Option(
        "--steps", "steps", "optimizer updates in total (a resumed run continues up to this)", {"type": int}
    ),
    Option(
        "--max-minutes",
        "max_minutes",
        "wall-clock budget of the training loop in minutes, summed over resumes (0 = none)",
        {"type": float},
    ),
    Option(
        "--resume",
        "resume",
        "continue from the newest checkpoint in --out",
        {"action": "store_true", "default": None},
    ),
    Option(
        "--init-from",
        "init_from",
        "start a fresh --out from another run's checkpoint (or its newest, "
        "given a run folder): its weights, optimizer state, step and priors, as --resume would; with "
        "checkpoints in --out, --resume continues those instead",
        {"type": Path, "metavar": "CHECKPOINT"},
    ),
    Option("--seed", "seed", "seed of weights, data order, augmentation, dropout", {"type": int}),
    Option("--log-every", "log_every", "steps between train metric rows", {"type": int}),
    Option("--val-every", "val_every", "steps between validations (0 = only at the end)", {"type": int}),
    Option(
        "--ckpt-every",
        "ckpt_every",
        "steps between checkpoints (one is also written at the end)",
        {"type": int},
    ),
    Option("--keep-checkpoints", "keep_checkpoints", "newest N checkpoints kept (0 = all)", {"type": int}),
    Option(
        "--keep-steps",
        "keep_steps",
        "also checkpoint at these steps and never prune them (a learning curve's points)",
        {"type": "steps", "metavar": "S1,S2,..."},
    ),
    Option("--device", "device", "cpu or cuda", {"choices": ("cpu", "cuda")}),
    Option("--threads", "threads", "torch intra-op threads (0 = torch's default)", {"type": int}),
    Option(
        "--precision",
        "precision",
        "auto (bf16 where the CPU/GPU has it, else fp32), fp32, bf16, fp16 (CUDA)",
        {"choices": PRECISIONS},
    ),
    Option(
        "--channels-last",
        "channels_last",
        "channels_last memory format (helps on CUDA)",
        {"action": "store_true", "default": None},
    ),
    Option(
        "--sync-batchnorm",
        "sync_batchnorm",
        "under torchrun: SyncBatchNorm over the global batch (CUDA)",
        {"action": "store_true", "default": None},
    ),
    # optimisation
    Option("--batch-size", "batch_size", "per process", {"type": int}, "optimisation"),
    Option("--lr", "optim.lr", "Adam learning rate", {"type": float}, "optimisation"),
    Option(
        "--lr-decay-every",
        "optim.lr_decay_every",
        "halve the lr every N steps (0 = off)",
        {"type": int},
        "optimisation",
    ),
    # SNCM loss
    Option(
        "--matching-weight",
        "loss.matching_weight",
        "w_a; 0 = plain CIL (training/README.md)",
        {"type": float},
        "SNCM loss",
    ),
    Option(
        "--priors",
        "priors_file",
        "priors file (.npy (4, 200) or .json); none given: from --data",
        {"type": Path},
        "SNCM loss",
    ),
    Option(
        "--memory-capacity",
        "loss.memory_capacity",
        "samples per command memory unit",
        {"type": int},
        "SNCM loss",
    ),
    Option(
        "--memory-sample",
        "loss.memory_sample_size",
        "samples drawn from each unit per step",
        {"type": int},
        "SNCM loss",
    ),
    Option(
        "--bandwidth",
        "loss.bandwidth",
        "soft-histogram kernel std in steer units",
        {"type": float},
        "SNCM loss",
    ),
    Option(
        "--action-weights",
        "loss.action_weights",
        "weights of the action MSE per output",
        {"type": "action_weights", "metavar": "STEER,THROTTLE,BRAKE"},
        "SNCM loss",
    ),
    Option(
        "--matching-pass",
        "loss.matching_pass",
        "outputs the matching term sees: clean (dropout-free pass) or dropout (train mode)",
        {"choices": MATCHING_PASSES},
        "SNCM loss",
    ),
    # model
    Option(
        "--speed-head",
        "model.speed_head",
        "CIL's speed-prediction head (training aid, not exported)",
        _switch(),
        "model",
    ),
    Option("--speed-weight", "loss.speed_weight", "loss weight of the speed head", {"type": float}, "model"),
    Option(
        "--dropout",
        None,
        "drop probabilities: image FCs, speed FCs, join, branch FC 1, branch FC 2",
        {"type": "dropout", "metavar": "IMG,SPEED,JOIN,BR1,BR2"},
        "model",
    ),
)
GROUPS = ("data", "run", "optimisation", "SNCM loss", "model")


@functools.cache
def _preset_configs() -> dict[str, object]:
    """Each preset resolved once (the parser reads every option's default from them)."""
    return {n: preset(n, data=DataConfig(train_dir=Path("DATA")), out_dir=Path("RUN")) for n in PRESET_NAMES}


def preset_values(path: str | None) -> dict[str, object]:
    """What each preset sets the field at ``path`` to (the help's defaults)."""
    out = {}
    for name, cfg in _preset_configs().items():
        if path is None:  # --dropout
            m = cfg.model
            out[name] = (m.dropout_image_fc, m.dropout_speed_fc, m.dropout_join, *m.dropout_branch)
            continue
        value = cfg
        for part in path.split("."):
            value = getattr(value, part)
        out[name] = value
    return out


def _shown(value, path: str | None = None) -> str:
    if path == "data.augment":
        return "on" if value is not None else "off"
    if value is True:
        return "on"
    if value is False:
        return "off"
    if value is None:
        return "none"
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value) or "none"
    return str(value)


def default_text(option: Option) -> str:
    """``(default: X)``, or ``(default: X with --config default; Y with tiny)`` where presets differ."""
    values = {k: _shown(v, option.path) for k, v in preset_values(option.path).items()}
    if len(set(values.values())) == 1:
        return f"(default: {next(iter(values.values()))})"
    return "(default: " + "; ".join(f"{v} with --config {k}" for k, v in values.items()) + ")"


def build_parser() -> argparse.ArgumentParser:
    """The flags, one argument group per config part; each default shown is the presets' own."""
    p = ArgumentParser(
        prog="sncm-train",
        description="Train a multi-branch CIL policy with the SNCM matching loss on CIL HDF5 files.",
        epilog="Writes RUN/checkpoints/step_*.pt, priors.png, priors.json, train.csv, val.csv, tb/ (TensorBoard), "
        "val_steering.png, config.json. SIGINT/SIGTERM stop after the current step with a checkpoint; "
        "--resume continues exactly.",
    )
    groups = {name: p.add_argument_group(name) for name in GROUPS}
    groups["data"].add_argument(
        "--data",
        required=True,
        type=Path,
        action="append",
        help="folder of CIL data_*.h5 files (searched recursively); repeat it to train on several, "
        "read in the order given",
    )
    groups["run"].add_argument("--out", required=True, type=Path, help="run folder (checkpoints, logs, PNGs)")
    groups["run"].add_argument(
        "--config",
        choices=PRESET_NAMES,
        default="default",
        help="preset: default (the seed's settings and CIL's recipe) or tiny (~1 min on 2 cores); the "
        "options below change it",
    )
    types = {"steps": _steps, "action_weights": _numbers(3, "steer, throttle, brake"), "dropout": _floats}
    for o in OPTIONS:
        kwargs = {"default": None, **o.kwargs}
        if isinstance(kwargs.get("type"), str):
            kwargs["type"] = types[kwargs["type"]]
        groups[o.group].add_argument(o.flag, help=f"{o.help} {default_text(o)}", **kwargs)
    groups["run"].add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _numbers(n: int, names: str):
    """An argparse type: ``n`` comma-separated numbers (``names`` says which, for the error)."""

    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
        if len(values) != n:
            raise argparse.ArgumentTypeError(f"expected {n} numbers ({names}), got {len(values)}")
        return values

    return parse


_floats = _numbers(5, "image, speed, join, branch 1, branch 2")


def _steps(text: str) -> tuple[int, ...]:
    try:
        steps = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated steps, got {text!r}") from None
    if not steps or min(steps) < 1:
        raise argparse.ArgumentTypeError(f"expected steps >= 1, got {text!r}")
    return steps


def config_from_args(a: argparse.Namespace):
    """The resolved ``TrainConfig``: the preset, then every option that was given."""
    parts: dict[str, dict] = {"": {}, "data": {}, "optim": {}, "loss": {}, "model": {}}
    for o in OPTIONS:
        value = getattr(a, o.flag[2:].replace("-", "_"))
        if value is None:
            continue
        if o.path is None:  # --dropout
            img, spd, join, b1, b2 = value
            parts["model"].update(
                dropout_image_fc=img, dropout_speed_fc=spd, dropout_join=join, dropout_branch=(b1, b2)
            )
            continue
        if o.path == "data.augment":
            value = AugmentConfig() if value else None
        section, _, name = o.path.rpartition(".")
        parts[section][name] = value
    data_dir = {"train_dir": a.data[0], "extra_dirs": tuple(a.data[1:])}
    cfg = preset(
        a.config,
        data=DataConfig(**data_dir),
        out_dir=a.out,
        progress=not a.no_progress,
        **parts[""],
    )
    return cfg.replace(
        data=dataclasses.replace(cfg.data, **parts["data"]),  # after the preset's own data settings
        optim=dataclasses.replace(cfg.optim, **parts["optim"]),
        loss=dataclasses.replace(cfg.loss, **parts["loss"]),
        model=dataclasses.replace(cfg.model, **parts["model"]),
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        cfg = config_from_args(args)
    except ValueError as exc:  # a config field out of range: the message names it
        print(f"sncm-train: error: {exc}", file=sys.stderr)
        return 2
    try:
        from sncm.training.checkpoint import load_checkpoint
        from sncm.training.trainer import summarise, train

        path = train(cfg)
        if int(os.environ.get("RANK", "0")) == 0:
            print(f"checkpoint: {path} ({summarise(load_checkpoint(path))})")
        return 0
    except SNCMError as exc:
        print(f"sncm-train: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sncm-train: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
