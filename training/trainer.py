"""The trainer: ``train(cfg) -> Path`` of the final checkpoint; ``train_step`` is one update.

Public API (the demo calls it)::

    from sncm.training.config import DataConfig, preset
    from sncm.training.trainer import train
    cfg = preset("tiny", data=DataConfig(train_dir="data/train", val_dir="data/val"), out_dir="runs/x")
    ckpt = train(cfg)                     # RUN/checkpoints/step_0000200.pt
    ckpt = train(cfg.replace(steps=400, resume=True))   # continues the same run

A run folder holds ``config.json``, ``data_summary.json``, ``priors.json``, ``priors.png``,
``train.csv``, ``val.csv``, ``tb/`` (TensorBoard), ``val_steering.png`` and ``checkpoints/``.

Exact resume: everything random in a step is derived from (seed, step, rank) -- the batch
(``sampling.StepBatchSampler``), its augmentations, dropout (torch's RNG is re-seeded each step)
and the memory-unit samples -- so a checkpoint needs only weights, optimizer, memory units and the
step, and an interrupted and resumed run computes what one uninterrupted run computes.
SIGINT/SIGTERM stop the run after the current step with a checkpoint; a second SIGINT aborts.
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from sncm import provenance
from sncm.commands import COMMAND_NAMES, COMMANDS
from sncm.errors import CheckpointError
from sncm.frame import MAX_SPEED_MS
from sncm.progress import bar as progress_bar
from sncm.runtime import cpu_has_bf16
from sncm.steering import bhattacharyya_distance, histogram
from sncm.training import distributed
from sncm.training.checkpoint import (
    Checkpoint,
    best_checkpoint_path,
    checkpoint_path,
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    save_checkpoint,
)
from sncm.training.config import TrainConfig, resume_mismatches
from sncm.training.data import ACTION, COMMAND, IMAGE, SPEED, CILDataset, collate, make_loader
from sncm.training.loss import SNCMLoss, action_loss
from sncm.training.metrics import MetricsLogger
from sncm.training.model import SNCMPolicy
from sncm.training.priors import load_priors, plot_priors, priors_from_steers, save_priors_json
from sncm.training.reader import read_steer_by_command
from sncm.training.sampling import StepBatchSampler, derive_seed

log = logging.getLogger(__name__)

_DROPOUT_STREAM, _MEMORY_STREAM = 1, 2  # derive_seed tags
RNG_SCHEME = "per-step: batch, augmentation, dropout and memory samples derive from (seed, step, rank)"


@dataclass
class Run:
    """What the loop works on; built by ``build_run``, saved by ``save``."""

    cfg: TrainConfig
    dist: distributed.DistInfo
    device: torch.device
    model: SNCMPolicy  # the plain module (saved, validated)
    net: torch.nn.Module  # what trains: ``model`` or its DDP wrapper
    optimizer: torch.optim.Optimizer
    loss_fn: SNCMLoss
    priors: np.ndarray  # (4, 200) float64
    train_ds: CILDataset
    val_ds: CILDataset | None
    step: int = 0
    metrics: dict[str, dict[str, float]] = field(default_factory=lambda: {"train": {}, "val": {}})
    data_summary: dict[str, int] = field(default_factory=dict)
    window: list[dict[str, float]] = field(default_factory=list)  # train rows since the last log boundary
    precision: str = "fp32"  # resolved: fp32, bf16 or fp16
    scaler: torch.amp.GradScaler | None = None  # fp16 only
    best: dict[str, float] = field(
        default_factory=dict
    )  # {"step", "action"} of best.pt (lowest val action MSE)
    train_seconds: float = 0.0  # wall time spent in the loop, summed over resumes
    stopped_by_budget: bool = False


def _to_device(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def resolve_precision(precision: str, device: torch.device) -> str:
    """``auto`` -> ``bf16`` where the device computes it natively (a CPU with AVX-512-BF16 or AMX, a
    CUDA GPU with bf16), else ``fp32``; named precisions are checked against the device."""
    if precision == "auto":
        if device.type == "cuda":
            return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
        return "bf16" if cpu_has_bf16() else "fp32"
    if precision == "fp16" and device.type != "cuda":
        raise ValueError("precision fp16 needs a CUDA device (on CPU use bf16)")
    return precision


def autocast(precision: str, device: torch.device):
    """The model's autocast context for a resolved precision (a no-op for fp32)."""
    dtype = {"bf16": torch.bfloat16, "fp16": torch.float16}.get(precision)
    return torch.autocast(device_type=device.type, dtype=dtype or torch.float32, enabled=dtype is not None)


def train_step(
    net: torch.nn.Module,
    batch: dict[str, torch.Tensor],
    loss_fn: SNCMLoss,
    optimizer: torch.optim.Optimizer,
    *,
    lr: float,
    generator: torch.Generator,
    precision: str = "fp32",
    scaler: torch.amp.GradScaler | None = None,
) -> dict[str, float]:
    """One update: the commanded branch's action (with dropout), its dropout-free twin for the
    matching term (``LossConfig.matching_pass`` = "clean"), the speed head if any; action + w_a *
    matching (+ speed), backward, Adam step. The model runs under ``precision``'s autocast; the loss,
    the soft histograms and the optimizer stay float32."""
    net.train()
    for group in optimizer.param_groups:
        group["lr"] = lr
    cfg = loss_fn.cfg
    clean = cfg.matching_pass == "clean"
    image, speed, command, action = batch[IMAGE], batch[SPEED], batch[COMMAND], batch[ACTION]
    with autocast(precision, image.device):
        out_m = net(image, speed, command, clean=clean, clean_grad=cfg.matching_weight > 0)
    speed_target = speed.float() / MAX_SPEED_MS if out_m.speed is not None else None
    out = loss_fn(
        out_m.action,
        action,
        command,
        generator,
        match_pred=out_m.clean,
        speed_pred=out_m.speed,
        speed_target=speed_target,
    )
    optimizer.zero_grad(set_to_none=True)
    if scaler is not None:
        scaler.scale(out.total).backward()
        scaler.step(optimizer)
        scaler.update()
    else:
        out.total.backward()
        optimizer.step()
    loss = float(out.action + cfg.matching_weight * out.matching)
    row = {"loss": loss, "action": float(out.action), "matching": float(out.matching)}
    if out.speed is not None:
        row["speed"] = float(out.speed)
        row["loss"] = loss + cfg.speed_weight * row["speed"]
    row.update({f"db_{n}": float(v) for n, v in zip(COMMAND_NAMES, out.per_command, strict=True)})
    return row


def _val_indices(n: int, max_frames: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, num=min(n, max_frames)).astype(np.int64))


@torch.no_grad()
def validate(run: Run) -> tuple[dict[str, float], np.ndarray]:
    """Per-branch weighted MSE, eval-mode output std and D_B of the outputs' hard histogram vs the
    prior per command (the statistic the service's monitor computes), always in float32.

    ``db_expert_*`` is the D_B of the val frames' expert steer: the reference a perfect policy
    would reach with this many frames.

    Returns the metrics and the outputs' histograms (4, 200) (zeros for an absent command).
    """
    cfg = run.cfg.data
    idx = _val_indices(len(run.val_ds), cfg.val_max_frames)
    batches = [idx[i : i + cfg.val_batch_size].tolist() for i in range(0, len(idx), cfg.val_batch_size)]
    loader = torch.utils.data.DataLoader(
        run.val_ds,
        batch_sampler=batches,
        num_workers=cfg.num_workers,
        collate_fn=collate,
        generator=torch.Generator().manual_seed(0),
    )
    was_training = run.model.training
    run.model.eval()
    sq_err, steers, expert = {c: [] for c in COMMANDS}, {c: [] for c in COMMANDS}, {c: [] for c in COMMANDS}
    for batch in loader:
        batch = _to_device(batch, run.device)
        pred = run.model(batch[IMAGE], batch[SPEED], batch[COMMAND])  # (B, 3)
        for c in COMMANDS:
            sel = batch[COMMAND] == int(c)
            if sel.any():
                sq_err[c].append(
                    float(action_loss(pred[sel], batch[ACTION][sel], run.loss_fn.cfg.action_weights))
                    * int(sel.sum())
                )
                steers[c].append(pred[sel, 0].cpu().numpy())
                expert[c].append(batch[ACTION][sel, 0].cpu().numpy())
    run.model.train(was_training)
    metrics: dict[str, float] = {}
    hists = np.zeros_like(run.priors)
    total_err, total_n, dbs = 0.0, 0, []
    for c in COMMANDS:
        s = np.concatenate(steers[c]) if steers[c] else np.zeros(0)
        metrics[f"mse_{c.label}"] = sum(sq_err[c]) / len(s) if len(s) else float("nan")
        metrics[f"db_{c.label}"] = metrics[f"db_expert_{c.label}"] = float("nan")
        metrics[f"std_{c.label}"] = float(np.std(s)) if len(s) else float("nan")  # eval-mode spread
        if len(s):
            hists[c] = histogram(s)
            dbs.append(float(bhattacharyya_distance(run.priors[c], hists[c])))
            metrics[f"db_{c.label}"] = dbs[-1]
            # The same statistic for the val set's own expert steer: what a perfect imitator would score
            # with this many frames (a hard 200-bin histogram of few values is far from a smooth prior).
            metrics[f"db_expert_{c.label}"] = float(
                bhattacharyya_distance(run.priors[c], histogram(np.concatenate(expert[c])))
            )
        total_err, total_n = total_err + sum(sq_err[c]), total_n + len(s)
    metrics["action"] = total_err / max(total_n, 1)
    metrics["matching"] = float(np.mean(dbs)) if dbs else float("nan")
    return metrics, hists


def _resolve_priors(cfg: TrainConfig, train_ds: CILDataset, ckpt: dict | None) -> np.ndarray:
    if ckpt is not None:
        return ckpt.priors.double().numpy()
    if cfg.priors_file is not None:
        return load_priors(cfg.priors_file)
    return priors_from_steers(read_steer_by_command(train_ds.index), cfg.prior_pseudo_count)


def _load_resume(cfg: TrainConfig) -> dict | None:
    """The checkpoint a run continues: the newest in ``out_dir`` with ``resume``; in a fresh
    ``out_dir``, ``init_from`` (another run's checkpoint); else None (a new run)."""
    existing = list_checkpoints(cfg.out_dir)
    if not cfg.resume:
        if existing:
            raise CheckpointError(
                "run folder already holds checkpoints: pass --resume (resume=True) to continue it, or choose another --out",
                where=str(cfg.out_dir),
            )
        if cfg.init_from is None:
            return None
    fresh = not existing and cfg.init_from is not None
    path = latest_checkpoint(cfg.init_from if fresh else cfg.out_dir)
    ckpt = load_checkpoint(path)
    if ckpt.step > cfg.steps:
        raise CheckpointError(
            f"checkpoint is at step {ckpt.step}, beyond the requested {cfg.steps} steps", where=str(path)
        )
    if ckpt.config is None:
        raise CheckpointError(
            "checkpoint has no training config: it was not written by the trainer", where=str(path)
        )
    bad = resume_mismatches(ckpt.config.to_dict(), cfg)
    if bad:
        raise CheckpointError(
            "cannot resume with a different configuration: " + "; ".join(bad), where=str(path)
        )
    return ckpt


def build_run(cfg: TrainConfig) -> Run:
    """Datasets, priors, model, optimizer and loss; restored from the newest checkpoint on resume."""
    device = torch.device(cfg.device)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    info = distributed.setup(device)
    ckpt = _load_resume(cfg)
    train_ds = CILDataset(
        [cfg.data.train_dir, *cfg.data.extra_dirs],
        augment=cfg.data.augment,
        skip_bad_files=cfg.data.skip_bad_files,
    )
    val_ds = (
        CILDataset(cfg.data.val_dir, skip_bad_files=cfg.data.skip_bad_files) if cfg.data.val_dir else None
    )
    priors = _resolve_priors(cfg, train_ds, ckpt)
    precision = resolve_precision(cfg.precision, device)
    torch.manual_seed(cfg.seed)  # identical initial weights on every rank (DDP also broadcasts rank 0's)
    model = SNCMPolicy(cfg.model).to(device)
    if cfg.channels_last:
        model = model.to(memory_format=torch.channels_last)
    if cfg.sync_batchnorm and info.distributed:
        if device.type != "cuda":
            raise ValueError(
                "sync_batchnorm needs CUDA devices: torch's SyncBatchNorm has no CPU (gloo) implementation"
            )
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    optimizer = torch.optim.Adam(
        model.parameters(), lr=cfg.optim.lr, betas=cfg.optim.betas, weight_decay=cfg.optim.weight_decay
    )
    gather = distributed.all_gather_variable if info.distributed else (lambda t: t)
    loss_fn = SNCMLoss(
        cfg.loss, torch.as_tensor(priors, device=device), gather=gather, world_size=info.world_size
    )
    run = Run(cfg, info, device, model, model, optimizer, loss_fn, priors, train_ds, val_ds)
    run.precision = precision
    run.scaler = torch.amp.GradScaler("cuda") if precision == "fp16" else None
    run.data_summary = train_ds.summary()
    if ckpt is not None:
        model.load_state_dict(ckpt.model)
        optimizer.load_state_dict(ckpt.optimizer)
        loss_fn.memory.load_state_dict(ckpt.memory)
        run.step = ckpt.step
        run.metrics = {k: dict(v) for k, v in ckpt.metrics.items()} or run.metrics
        run.window = [dict(r) for r in ckpt.extra.get("train_window", [])]
        run.best = dict(ckpt.extra.get("best", {}))
        run.train_seconds = float(ckpt.extra.get("train_seconds", 0.0))
        if run.scaler is not None and "scaler" in ckpt.extra:
            run.scaler.load_state_dict(ckpt.extra["scaler"])
        torch.set_rng_state(ckpt.rng["torch"])
    if info.distributed:
        run.net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    return run


def _payload(run: Run) -> Checkpoint:
    extra = {
        "train_window": run.window,  # so a resumed run's first log row averages what one run's would
        "data_summary": run.data_summary,
        "world_size": run.dist.world_size,
        "precision": run.precision,
        "best": run.best,
        "train_seconds": run.train_seconds,
        "stopped_by_budget": run.stopped_by_budget,
    }
    if run.scaler is not None:
        extra["scaler"] = run.scaler.state_dict()
    return Checkpoint(
        model=run.model.state_dict(),
        model_config=run.cfg.model,
        priors=torch.as_tensor(run.priors, dtype=torch.float64),
        step=run.step,
        config=run.cfg,
        memory=run.loss_fn.memory.state_dict(),
        optimizer=run.optimizer.state_dict(),
        rng={"torch": torch.get_rng_state(), "seed": run.cfg.seed, "scheme": RNG_SCHEME},
        metrics=run.metrics,
        extra=extra,
    )


def save(run: Run) -> Path:
    """Checkpoint the run at its current step (rank 0 writes; every rank gets the path)."""
    path = checkpoint_path(run.cfg.out_dir, run.step)
    if run.dist.is_main:
        save_checkpoint(path, _payload(run))
        if run.cfg.keep_checkpoints:
            prunable = [(k, c) for k, c in list_checkpoints(run.cfg.out_dir) if k not in run.cfg.keep_steps]
            for _, old in prunable[: -run.cfg.keep_checkpoints]:
                old.unlink(missing_ok=True)
    distributed.barrier(run.dist)
    return path


def _save_if_best(run: Run) -> None:
    """After a validation: ``checkpoints/best.pt`` when the validation action MSE is the lowest so far.

    The criterion is the action MSE alone, for every matching weight, so choosing the checkpoint
    does not itself favour the matching loss when SNCM and CIL runs are compared."""
    val = run.metrics.get("val", {}).get("action", float("nan"))
    if not np.isfinite(val) or (run.best and val >= run.best["action"]):
        return
    run.best = {"step": run.step, "action": float(val)}
    save_checkpoint(best_checkpoint_path(run.cfg.out_dir), _payload(run))


def _write_run_files(run: Run) -> None:
    out = run.cfg.out_dir
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(run.cfg.to_dict(), indent=2))
    summary = {**run.data_summary, "skipped": [f"{b.path}: {b.reason}" for b in run.train_ds.skipped]}
    (out / "data_summary.json").write_text(json.dumps(summary, indent=2))
    save_priors_json(run.priors, out / "priors.json")
    plot_priors(run.priors, out / "priors.png", title="steering priors per command (training set)")
    # one line per start or resume: the code, command, packages and CPU this part of the run used
    # (a run resumed on another machine, or after a commit, says so here)
    start = {"started_at_step": run.step, "precision": run.precision, **provenance.describe(base=out)}
    with (out / "provenance.jsonl").open("a") as fh:
        fh.write(json.dumps(start) + "\n")


def _validate_and_log(run: Run, logger: MetricsLogger) -> None:
    if run.val_ds is None or not run.dist.is_main:
        return
    metrics, hists = validate(run)
    run.metrics["val"] = metrics
    logger.log("val", run.step, metrics)
    _save_if_best(run)
    plot_priors(
        run.priors,
        run.cfg.out_dir / "val_steering.png",
        hists,
        title=f"validation outputs at step {run.step}",
    )


class _StopFlag:
    """Set by SIGINT/SIGTERM; the loop checkpoints and returns after the current step."""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum, frame) -> None:
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True
        log.warning("signal %s: stopping after this step with a checkpoint", signum)


@contextmanager
def _graceful_stop():
    flag = _StopFlag()
    if threading.current_thread() is not threading.main_thread():  # signals only reach the main thread
        yield flag
        return
    old = {s: signal.signal(s, flag) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _agree(run: Run, *flags: bool) -> tuple[bool, ...]:
    """Each flag true on any rank is true on every rank (one all-reduce for all of them), so every
    rank stops, validates and checkpoints at the same step."""
    if not run.dist.distributed:
        return tuple(flags)
    t = torch.tensor([int(f) for f in flags])
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return tuple(bool(v) for v in t.tolist())


def _log_train(run: Run, logger: MetricsLogger, sampler, timed_steps: int, elapsed: float) -> None:
    rows = run.window
    mean = {
        k: float(np.nanmean([r[k] for r in rows])) if any(np.isfinite(r[k]) for r in rows) else float("nan")
        for k in rows[0]
    }
    if run.dist.distributed:  # the action loss is per rank; the matching terms are already global
        t = torch.tensor([mean["action"], mean["loss"] - mean["action"]], dtype=torch.float64)
        dist.all_reduce(t)
        mean["action"] = float(t[0]) / run.dist.world_size
        mean["loss"] = mean["action"] + float(t[1]) / run.dist.world_size
    mean["lr"] = run.cfg.optim.lr_at(run.step - 1)
    mean["epoch"] = sampler.epoch(run.step)
    mean["samples_per_s"] = timed_steps * run.cfg.batch_size * run.dist.world_size / max(elapsed, 1e-9)
    run.metrics["train"] = mean
    logger.log("train", run.step, mean)


def train(cfg: TrainConfig) -> Path:
    """Train (or, with ``cfg.resume``, continue) a run; returns the final checkpoint's path."""
    run = build_run(cfg)
    try:
        return _loop(run)
    finally:
        run.train_ds.close()
        distributed.teardown(run.dist)


def _loop(run: Run) -> Path:
    cfg, main = run.cfg, run.dist.is_main
    if main:
        _write_run_files(run)
    distributed.barrier(run.dist)
    # rows past the step this run starts from are a killed earlier attempt's (a resume, or a fresh start
    # killed before its first checkpoint): dropped, so no step is logged twice
    logger = MetricsLogger(cfg.out_dir, enabled=main, resume_step=run.step)
    table = run.train_ds.targets() if cfg.data.balanced else None
    sampler = StepBatchSampler(
        len(run.train_ds),
        cfg.batch_size,
        seed=cfg.seed,
        start_step=run.step,
        stop_step=cfg.steps,
        rank=run.dist.rank,
        world_size=run.dist.world_size,
        balanced=cfg.data.balanced,
        commands=None if table is None else table.command,
    )
    bar = progress_bar(
        total=cfg.steps, initial=run.step, disable=not (main and cfg.progress), desc="sncm-train", unit="step"
    )
    last, timed, t0 = None, 0, time.perf_counter()
    budget_s = cfg.max_minutes * 60.0
    with _graceful_stop() as stop:
        tick = time.perf_counter()
        for batch in make_loader(run.train_ds, sampler, cfg.data.num_workers):
            torch.manual_seed(derive_seed(cfg.seed, run.step, run.dist.rank, _DROPOUT_STREAM))
            gen = torch.Generator().manual_seed(
                derive_seed(cfg.seed, run.step, _MEMORY_STREAM)
            )  # same on all ranks
            batch = _to_device(batch, run.device)
            run.window.append(
                train_step(
                    run.net,
                    batch,
                    run.loss_fn,
                    run.optimizer,
                    lr=cfg.optim.lr_at(run.step),
                    generator=gen,
                    precision=run.precision,
                    scaler=run.scaler,
                )
            )
            run.step, timed = run.step + 1, timed + 1
            bar.update(1)
            if run.step % cfg.log_every == 0 or run.step == cfg.steps:
                _log_train(run, logger, sampler, timed, time.perf_counter() - t0)
                bar.set_postfix(
                    loss=f"{run.metrics['train']['loss']:.4f}",
                    match=f"{run.metrics['train']['matching']:.3f}",
                    refresh=False,
                )
                timed, t0 = 0, time.perf_counter()
                if run.step % cfg.log_every == 0:  # a final partial window stays open for a resume
                    run.window = []
            now = time.perf_counter()
            run.train_seconds, tick = run.train_seconds + (now - tick), now
            over_budget, stop_asked = _agree(
                run, bool(budget_s) and run.train_seconds >= budget_s, stop.requested
            )
            validated = False
            if (cfg.val_every and run.step % cfg.val_every == 0) or run.step == cfg.steps or over_budget:
                _validate_and_log(run, logger)
                distributed.barrier(run.dist)
                validated = True
            if over_budget:
                run.stopped_by_budget = True
                log.info("time budget of %.1f min reached at step %d", cfg.max_minutes, run.step)
            stopping = stop_asked or over_budget
            on_grid = cfg.ckpt_every and run.step % cfg.ckpt_every == 0
            if on_grid or run.step in cfg.keep_steps or run.step == cfg.steps or stopping:
                last = save(run)
            if stopping:
                break
            if validated:
                tick = time.perf_counter()  # validation and checkpoint time are not training time
    bar.close()
    logger.close()
    return last if last is not None else save(run)


def summarise(ckpt: Checkpoint) -> str:
    """One line about a loaded checkpoint, for logs and the CLI."""
    val = ckpt.val_metrics
    parts = [f"step {ckpt.step}"] + [
        f"val {k} {v:.4g}" for k, v in sorted(val.items()) if k in ("action", "matching")
    ]
    return ", ".join(parts)
