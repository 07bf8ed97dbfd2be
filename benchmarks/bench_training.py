"""Training throughput with and without the SNCM matching loss, and the scans behind the defaults.

    python benchmarks/bench_training.py                  # samples/s, w_a = 0 vs w_a > 0, same run
    python benchmarks/bench_training.py --grad-norms     # |grad action| vs |grad matching|
    python benchmarks/bench_training.py --scan-weight    # short trainings for several w_a
    python benchmarks/bench_training.py --scan-kernel    # toy: bandwidth vs reach and resolution
    python benchmarks/bench_training.py --precision [--data DIR --val DIR]   # fp32 vs bf16: samples/s
                                                          # and validation action MSE after the same steps

Throughput: batches are read once (real CIL files generated in a temp folder) and kept in memory,
then ``train_step`` runs in alternating blocks of w_a = 0 and w_a > 0 so both see the same machine
load; the figure is samples per second of optimizer updates (forward, loss, backward, Adam).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from sncm import machine, steering
from sncm.training.config import DataConfig, preset
from sncm.training.data import ACTION, COMMAND, IMAGE, SPEED, CILDataset, make_loader
from sncm.training.loss import MATCHING_WEIGHT, LossConfig, SNCMLoss, action_loss
from sncm.training.model import SNCMPolicy
from sncm.training.priors import priors_from_steers
from sncm.training.reader import read_steer_by_command
from sncm.training.sampling import StepBatchSampler
from sncm.training.synthetic import SyntheticSpec, write_synthetic_dataset
from sncm.training.trainer import train, train_step


def _data(root: Path, n_train: int = 4, n_val: int = 2) -> tuple[Path, Path]:
    write_synthetic_dataset(root / "train", SyntheticSpec(n_files=n_train, seed=1, quirks=True))
    write_synthetic_dataset(root / "val", SyntheticSpec(n_files=n_val, seed=2))
    return root / "train", root / "val"


def _batches(train_dir: Path, batch: int, n: int) -> list[dict[str, torch.Tensor]]:
    ds = CILDataset(train_dir)
    return list(make_loader(ds, StepBatchSampler(len(ds), batch, seed=0, stop_step=n)))


def throughput(args, train_dir: Path) -> None:
    batches = _batches(train_dir, args.batch, 8)
    priors = torch.from_numpy(priors_from_steers(read_steer_by_command(train_dir)))
    torch.manual_seed(0)
    model = SNCMPolicy()
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    weights = (0.0, MATCHING_WEIGHT)
    losses = {w: SNCMLoss(LossConfig(matching_weight=w), priors) for w in weights}
    times = {w: [] for w in weights}
    gen = torch.Generator().manual_seed(0)
    for rnd in range(args.rounds + 1):  # round 0 warms up
        for w in weights:
            t0 = time.perf_counter()
            for b in batches[: args.steps]:
                train_step(model, b, losses[w], opt, lr=1e-4, generator=gen)
            if rnd:
                times[w].append(time.perf_counter() - t0)
    print(
        f"batch {args.batch}, torch threads {torch.get_num_threads()}, {args.rounds} rounds x {args.steps} steps each"
    )
    rate = {w: args.steps * args.batch / np.median(times[w]) for w in weights}
    for w in weights:
        print(
            f"  w_a = {w:<5g} {rate[w]:7.1f} samples/s  (median of {len(times[w])} blocks; spread {min(times[w]):.2f}-{max(times[w]):.2f} s)"
        )
    print(f"  w_a > 0 / w_a = 0 time per step: {rate[0.0] / rate[MATCHING_WEIGHT]:.3f}")
    # The matching term alone (soft histograms, D_B, memory units; forward + backward), which the
    # step-level ratio above can hide in the machine's noise.
    loss = losses[MATCHING_WEIGHT]
    steer = torch.rand(args.batch, generator=gen) * 2 - 1
    command = torch.arange(args.batch) % 4
    t0, n = time.perf_counter(), 50
    for i in range(n):
        x = steer.clone().requires_grad_()
        loss.matching(x, command, torch.Generator().manual_seed(i))[0].backward()
    per_call = (time.perf_counter() - t0) / n
    step = args.batch / rate[MATCHING_WEIGHT]
    print(
        f"  matching term alone: {1e3 * per_call:.2f} ms per step = {100 * per_call / step:.1f} % of a {1e3 * step:.0f} ms step"
    )


def precision_compare(args, train_dir: Path, val_dir: Path, root: Path) -> None:
    """fp32 vs bf16 autocast: step throughput in alternating blocks (same batches, same load), then
    the validation action MSE (evaluated in fp32, as the exported graphs run) after the same number of
    steps of the default recipe from the same initial weights."""
    batches = _batches(train_dir, args.batch, args.steps)
    priors = torch.from_numpy(priors_from_steers(read_steer_by_command(train_dir)))
    precisions = ("fp32", "bf16")
    models, opts, losses = {}, {}, {}
    for p in precisions:
        torch.manual_seed(0)
        models[p] = SNCMPolicy()
        opts[p] = torch.optim.Adam(models[p].parameters(), lr=1e-4)
        losses[p] = SNCMLoss(LossConfig(), priors)
    times = {p: [] for p in precisions}
    gen = torch.Generator().manual_seed(0)
    for rnd in range(args.rounds + 1):  # round 0 warms up
        for p in precisions:
            t0 = time.perf_counter()
            for b in batches[: args.steps]:
                train_step(models[p], b, losses[p], opts[p], lr=1e-4, generator=gen, precision=p)
            if rnd:
                times[p].append(time.perf_counter() - t0)
    ms = {p: 1e3 * np.median(times[p]) / args.steps for p in precisions}
    print(
        f"batch {args.batch}, torch threads {torch.get_num_threads()}, {args.rounds} rounds x {args.steps} steps each"
    )
    for p in precisions:
        print(f"  {p}: {ms[p]:6.1f} ms/step, {1e3 * args.batch / ms[p]:6.1f} samples/s")
    print(f"  bf16 speed-up: {ms['fp32'] / ms['bf16']:.2f}x")
    print(
        f"accuracy: the default recipe for {args.acc_steps} steps of {args.batch} from the same weights, "
        f"validated in fp32 on {val_dir}"
    )
    vals = {}
    for p in precisions:
        cfg = preset(
            "default",
            data=DataConfig(train_dir=train_dir, val_dir=val_dir, val_max_frames=args.val_frames),
            out_dir=root / f"prec-{p}",
            steps=args.acc_steps,
            batch_size=args.batch,
            precision=p,
        )
        cfg = cfg.replace(
            progress=False,
            val_every=0,
            ckpt_every=0,
            log_every=max(args.acc_steps // 10, 1),
            threads=torch.get_num_threads(),
        )
        t0 = time.perf_counter()
        ckpt = torch.load(train(cfg), weights_only=True)
        vals[p] = ckpt["metrics"]["val"]["action"]
        print(f"  {p}: val action MSE {vals[p]:.5f} ({time.perf_counter() - t0:.0f} s)")
    print(f"  bf16 / fp32 val action MSE: {vals['bf16'] / vals['fp32']:.3f}")


def _grad_norm(model: torch.nn.Module, loss: torch.Tensor) -> float:
    grads = torch.autograd.grad(loss, [p for p in model.parameters()], retain_graph=True, allow_unused=True)
    return float(torch.sqrt(sum((g.double() ** 2).sum() for g in grads if g is not None)))


def grad_norms(
    args, train_dir: Path, model: SNCMPolicy | None = None, label: str = "initial weights"
) -> None:
    batches = _batches(train_dir, args.batch, 6)
    priors = torch.from_numpy(priors_from_steers(read_steer_by_command(train_dir)))
    if model is None:
        torch.manual_seed(0)
        model = SNCMPolicy()
    model.train()
    loss = SNCMLoss(LossConfig(), priors)
    rows = []
    for i, b in enumerate(batches):
        pred = model(b[IMAGE], b[SPEED], b[COMMAND])
        act = action_loss(pred, b[ACTION])
        match, _ = loss.matching(pred[:, 0], b[COMMAND], torch.Generator().manual_seed(i))
        if i >= 2:  # the first batches fill the memory units
            rows.append(
                (float(act.detach()), float(match.detach()), _grad_norm(model, act), _grad_norm(model, match))
            )
    a, m, ga, gm = np.mean(rows, axis=0)
    print(
        f"{label}: action {a:.4f}, matching {m:.3f}; |grad action| {ga:.4f}, |grad matching| {gm:.4f}, ratio {gm / ga:.2f}"
    )


def scan_weight(args, train_dir: Path, val_dir: Path, root: Path) -> None:
    print(
        f"{'w_a':>6} {'val action':>10} {'val D_B':>8}  per command D_B (follow_lane left right straight)  [expert reference]"
    )
    for w in args.weights:
        cfg = preset(
            "tiny",
            data=DataConfig(train_dir=train_dir, val_dir=val_dir),
            out_dir=root / f"w{w}",
            steps=args.scan_steps,
        )
        cfg = cfg.replace(
            progress=False, val_every=0, ckpt_every=0, loss=dataclasses.replace(cfg.loss, matching_weight=w)
        )
        ckpt = torch.load(train(cfg), weights_only=True)
        v = ckpt["metrics"]["val"]
        names = ("follow_lane", "left", "right", "straight")
        per = " ".join(f"{v['db_' + n]:.3f}" for n in names)
        ref = " ".join(f"{v['db_expert_' + n]:.3f}" for n in names)
        print(f"{w:>6g} {v['action']:>10.4f} {v['matching']:>8.3f}  {per}  [{ref}]")
        if w == 0.0:
            model = SNCMPolicy(cfg.model)
            model.load_state_dict(ckpt["model"])
            grad_norms(args, train_dir, model, label=f"after {args.scan_steps} CIL steps")


def _fit(prior_values: np.ndarray, h: float, start: float, spread: float, steps: int = 200) -> np.ndarray:
    """Free outputs tanh(theta) trained on the matching loss alone against the prior of ``prior_values``."""
    prior = torch.from_numpy(np.stack([steering.smoothed_prior(prior_values)] * 4))
    loss = SNCMLoss(LossConfig(memory_capacity=256, memory_sample_size=64, bandwidth=h), prior)
    theta = (
        torch.full((64,), start) + spread * torch.randn(64, generator=torch.Generator().manual_seed(2))
    ).requires_grad_()
    opt = torch.optim.Adam([theta], lr=0.005)
    for step in range(steps):
        v, _ = loss.matching(
            torch.tanh(theta), torch.ones(64, dtype=torch.long), torch.Generator().manual_seed(step)
        )
        opt.zero_grad()
        v.backward()
        opt.step()
    return torch.tanh(theta).detach().numpy()


def _describe(s: np.ndarray, mu: float, sd: float) -> str:
    q25, q50, q75 = np.percentile(s, [25, 50, 75])
    return f"median {q50:+.3f} IQR {q75 - q25:.3f} in-2sd {np.mean(np.abs(s - mu) < 2 * sd):.2f}"


def scan_kernel(args) -> None:
    """Matching loss alone on free outputs: how far the kernel reaches and how well it resolves."""
    rng = np.random.default_rng(0)
    wide, narrow = rng.normal(-0.1, 0.08, 5000), rng.normal(0.0, 0.03, 5000)
    print(
        "reach: prior N(-0.1, 0.08) (median -0.100, IQR 0.108, in-2sd 0.95); 64 outputs start at N(start, 0.03)"
    )
    for h in args.bandwidths:
        cells = [f"start {x:+.2f}: {_describe(_fit(wide, h, x, 0.03), -0.1, 0.08)}" for x in (0.0, 0.1, 0.25)]
        print(f"  h = {h:<5g} " + " | ".join(cells))
    print("resolution: prior N(0, 0.03) (IQR 0.040, in-2sd 0.95); outputs start at N(0.05, 0.1), 300 steps")
    for h in args.bandwidths:
        s = _fit(narrow, h, 0.05, 0.1, steps=300)
        d = steering.bhattacharyya_distance(steering.smoothed_prior(narrow), steering.histogram(s))
        print(f"  h = {h:<5g} {_describe(s, 0.0, 0.03)}, hard D_B {d:.3f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=64, help="batch size (seed: 64)")
    p.add_argument("--steps", type=int, default=5, help="steps per timed block")
    p.add_argument("--rounds", type=int, default=3, help="timed blocks per setting")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch default)")
    p.add_argument("--grad-norms", action="store_true")
    p.add_argument("--scan-weight", action="store_true")
    p.add_argument("--weights", type=float, nargs="+", default=[0.0, 0.03, 0.1, 0.3, 1.0])
    p.add_argument("--scan-steps", type=int, default=300)
    p.add_argument("--scan-kernel", action="store_true")
    p.add_argument("--bandwidths", type=float, nargs="+", default=[0.01, 0.02, 0.05])
    p.add_argument("--precision", action="store_true", help="fp32 vs bf16: throughput and accuracy")
    p.add_argument("--acc-steps", type=int, default=300, help="steps of each accuracy run (--precision)")
    p.add_argument("--val-frames", type=int, default=2000, help="validation frames (--precision)")
    p.add_argument("--data", type=Path, default=None, help="CIL training folder (default: synthetic files)")
    p.add_argument("--val", type=Path, default=None, help="CIL validation folder (with --data)")
    args = p.parse_args()
    print(f"machine: {machine.one_line()}", flush=True)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.scan_kernel:
        return scan_kernel(args)
    with tempfile.TemporaryDirectory() as tmp:
        train_dir, val_dir = (args.data, args.val or args.data) if args.data else _data(Path(tmp))
        if args.precision:
            precision_compare(args, train_dir, val_dir, Path(tmp))
        elif args.grad_norms:
            grad_norms(args, train_dir)
        elif args.scan_weight:
            scan_weight(args, train_dir, val_dir, Path(tmp))
        else:
            throughput(args, train_dir)


if __name__ == "__main__":
    main()
