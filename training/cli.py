"""``sncm-train``: train an SNCM (or, with ``--matching-weight 0``, a plain CIL) policy.

    sncm-train --data DIR --val DIR --out RUN --steps N [--config tiny] [--matching-weight W]
               [--priors FILE] [--resume] [--balanced] [--augment] ...
    torchrun --nproc_per_node 2 -m sncm.training.cli --data DIR --out RUN ...   # DDP (gloo on CPU)

Options left out keep the preset's value (``--config default`` = the seed's settings: Adam,
batch 64, lr 1e-4, memory units of 1000). Exit status: 0 done, 2 bad arguments or input
(the message names the file or value), 130 interrupted.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
from pathlib import Path

from sncm.errors import SNCMError
from sncm.training.augment import AugmentConfig
from sncm.training.config import CIL_LR_DECAY_EVERY, PRECISIONS, PRESET_NAMES, DataConfig, preset
from sncm.training.loss import MATCHING_PASSES


def build_parser() -> argparse.ArgumentParser:
    """The flags, one argument group a function (data, run, optimisation, SNCM loss, model)."""
    p = argparse.ArgumentParser(
        prog="sncm-train",
        description="Train a multi-branch CIL policy with the SNCM matching loss on CIL HDF5 files.",
        epilog="Writes RUN/checkpoints/step_*.pt, priors.png, priors.json, train.csv, val.csv, tb/ (TensorBoard), "
        "val_steering.png, config.json. SIGINT/SIGTERM stop after the current step with a checkpoint; "
        "--resume continues exactly.",
    )
    _data_options(p)
    _run_options(p)
    _optimisation_options(p)
    _loss_options(p)
    _model_options(p)
    return p


def _data_options(p: argparse.ArgumentParser) -> None:
    """The CIL folders and how batches are drawn from them."""
    g = p.add_argument_group("data")
    g.add_argument(
        "--data",
        required=True,
        type=Path,
        action="append",
        help="folder of CIL data_*.h5 files (searched recursively); repeat it to train on several, "
        "read in the order given",
    )
    g.add_argument(
        "--val",
        type=Path,
        default=None,
        help="held-out folder for validation (per-branch MSE, per-command D_B)",
    )
    g.add_argument("--workers", type=int, default=None, help="DataLoader worker processes (default 0)")
    g.add_argument(
        "--balanced",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="CIL's command-balanced batches (equal counts per command; default preset: on)",
    )
    g.add_argument(
        "--augment",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="CIL's image augmentations (brightness, contrast, blur, noise, dropout; default preset: on)",
    )
    g.add_argument(
        "--skip-bad-files", action="store_true", help="skip and count unreadable files instead of stopping"
    )
    g.add_argument(
        "--val-max-frames",
        type=int,
        default=None,
        help="validation frames at most (evenly spaced; default 2000)",
    )


def _run_options(p: argparse.ArgumentParser) -> None:
    """The run folder, its length, logging, checkpoints, device and precision."""
    g = p.add_argument_group("run")
    g.add_argument("--out", required=True, type=Path, help="run folder (checkpoints, logs, PNGs)")
    g.add_argument(
        "--config",
        choices=PRESET_NAMES,
        default="default",
        help="preset: default (seed settings) or tiny (~1 min on 2 cores)",
    )
    g.add_argument(
        "--steps",
        type=int,
        default=None,
        help="optimizer updates in total (a resumed run continues up to this)",
    )
    g.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="wall-clock budget of the training loop in minutes, summed over resumes (0 = none)",
    )
    g.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in --out")
    g.add_argument(
        "--init-from",
        type=Path,
        default=None,
        metavar="CHECKPOINT",
        help="start a fresh --out from another run's checkpoint (or its newest, given a run folder): its "
        "weights, optimizer state, step and priors, as --resume would; with checkpoints in --out, --resume "
        "continues those instead",
    )
    g.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed of weights, data order, augmentation, dropout (default 0)",
    )
    g.add_argument("--log-every", type=int, default=None, help="steps between train metric rows")
    g.add_argument(
        "--val-every", type=int, default=None, help="steps between validations (0 = only at the end)"
    )
    g.add_argument(
        "--ckpt-every",
        type=int,
        default=None,
        help="steps between checkpoints (one is also written at the end)",
    )
    g.add_argument(
        "--keep-checkpoints", type=int, default=None, help="newest N checkpoints kept (0 = all; default 3)"
    )
    g.add_argument(
        "--keep-steps",
        type=_steps,
        default=None,
        metavar="S1,S2,...",
        help="also checkpoint at these steps and never prune them (a learning curve's points)",
    )
    g.add_argument("--device", choices=("cpu", "cuda"), default=None, help="default cpu")
    g.add_argument("--threads", type=int, default=None, help="torch intra-op threads (0 = torch default)")
    g.add_argument(
        "--precision",
        choices=PRECISIONS,
        default=None,
        help="auto (bf16 where the CPU/GPU has it, else fp32; default preset), fp32, bf16, fp16 (CUDA)",
    )
    g.add_argument("--channels-last", action="store_true", help="channels_last memory format (helps on CUDA)")
    g.add_argument(
        "--sync-batchnorm",
        action="store_true",
        help="under torchrun: SyncBatchNorm over the global batch (CUDA)",
    )
    g.add_argument("--no-progress", action="store_true", help="no progress bar")


def _optimisation_options(p: argparse.ArgumentParser) -> None:
    """Adam and the learning-rate schedule."""
    g = p.add_argument_group("optimisation")
    g.add_argument("--batch-size", type=int, default=None, help="per process (default 64, seed)")
    g.add_argument("--lr", type=float, default=None, help="Adam learning rate (default 1e-4, seed)")
    g.add_argument(
        "--lr-decay-every",
        type=int,
        default=None,
        help=f"halve the lr every N steps (default preset: CIL's {CIL_LR_DECAY_EVERY}; 0 = off)",
    )


def _loss_options(p: argparse.ArgumentParser) -> None:
    """The matching term: weight, priors, memory units, soft histogram."""
    g = p.add_argument_group("SNCM loss")
    g.add_argument(
        "--matching-weight",
        type=float,
        default=None,
        help="w_a; 0 = plain CIL (default in training/README.md)",
    )
    g.add_argument(
        "--priors", type=Path, default=None, help="priors file (.npy (4, 200) or .json); default: from --data"
    )
    g.add_argument(
        "--memory-capacity",
        type=int,
        default=None,
        help="samples per command memory unit (default 1000, seed)",
    )
    g.add_argument(
        "--memory-sample", type=int, default=None, help="samples drawn from each unit per step (default 64)"
    )
    g.add_argument("--bandwidth", type=float, default=None, help="soft-histogram kernel std in steer units")
    g.add_argument(
        "--action-weights",
        type=_numbers(3, "steer, throttle, brake"),
        default=None,
        metavar="STEER,THROTTLE,BRAKE",
        help="weights of the action MSE per output (default CIL's 0.5,0.45,0.05)",
    )
    g.add_argument(
        "--matching-pass",
        choices=MATCHING_PASSES,
        default=None,
        help="outputs the matching term sees: clean (dropout-free pass, default) or dropout (train mode)",
    )


def _model_options(p: argparse.ArgumentParser) -> None:
    """The seed's network: speed head and dropout."""
    g = p.add_argument_group("model")
    g.add_argument(
        "--speed-head",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="CIL's speed-prediction head (training aid, not exported)",
    )
    g.add_argument(
        "--speed-weight", type=float, default=None, help="loss weight of the speed head (default 0.05, CIL)"
    )
    g.add_argument(
        "--dropout",
        type=_floats,
        default=None,
        metavar="IMG,SPEED,JOIN,BR1,BR2",
        help="drop probabilities: image FCs, speed FCs, join, branch FC 1, branch FC 2 (default CIL's 0.3,0.5,0.5,0.5,0)",
    )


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


def _pick(**kv):
    return {k: v for k, v in kv.items() if v is not None}


def config_from_args(a: argparse.Namespace):
    """The resolved ``TrainConfig``: the preset, then every option that was given."""
    data = DataConfig(
        train_dir=a.data[0],
        extra_dirs=tuple(a.data[1:]),
        val_dir=a.val,
        skip_bad_files=a.skip_bad_files,
        **_pick(num_workers=a.workers, val_max_frames=a.val_max_frames),
    )
    top = _pick(
        steps=a.steps,
        seed=a.seed,
        log_every=a.log_every,
        val_every=a.val_every,
        ckpt_every=a.ckpt_every,
        keep_checkpoints=a.keep_checkpoints,
        keep_steps=a.keep_steps,
        device=a.device,
        threads=a.threads,
        batch_size=a.batch_size,
        priors_file=a.priors,
        precision=a.precision,
        max_minutes=a.max_minutes,
        init_from=a.init_from,
    )
    if a.channels_last:
        top["channels_last"] = True
    if a.sync_batchnorm:
        top["sync_batchnorm"] = True
    cfg = preset(a.config, data=data, out_dir=a.out, resume=a.resume, progress=not a.no_progress, **top)
    data_changes = _pick(balanced=a.balanced)
    if a.augment is not None:
        data_changes["augment"] = AugmentConfig() if a.augment else None
    optim = _pick(lr=a.lr, lr_decay_every=a.lr_decay_every)
    loss = _pick(
        matching_weight=a.matching_weight,
        memory_capacity=a.memory_capacity,
        memory_sample_size=a.memory_sample,
        bandwidth=a.bandwidth,
        matching_pass=a.matching_pass,
        speed_weight=a.speed_weight,
        action_weights=a.action_weights,
    )
    model = _pick(speed_head=a.speed_head)
    if a.dropout is not None:
        img, spd, join, b1, b2 = a.dropout
        model.update(dropout_image_fc=img, dropout_speed_fc=spd, dropout_join=join, dropout_branch=(b1, b2))
    return cfg.replace(
        data=dataclasses.replace(cfg.data, **data_changes),
        optim=dataclasses.replace(cfg.optim, **optim),
        loss=dataclasses.replace(cfg.loss, **loss),
        model=dataclasses.replace(cfg.model, **model),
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
