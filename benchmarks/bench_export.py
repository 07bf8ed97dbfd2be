"""Export benchmark: parity figures, single-frame latency and batch-32 throughput of a bundle in
onnxruntime against the PyTorch model (same process, same thread count), and int8 against fp32.

    .venv/bin/python benchmarks/bench_export.py                  # default-size model, random weights
    .venv/bin/python benchmarks/bench_export.py --checkpoint RUN/checkpoints/step_0001000.pt --val DATA

Without ``--checkpoint`` it builds a checkpoint of the full-size architecture (feature dim 512) with
random weights and a small synthetic validation folder, and exports it with ``--int8``: speed does not
depend on the weights. Backends are measured in interleaved rounds and the median round is reported,
because the machine is shared and noisy; compare the ratios, which are measured in one run.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from sncm import machine
from sncm.export import ExportConfig, export_bundle
from sncm.frame import FRAME_SHAPE
from sncm.manifest import load_bundle_manifest
from sncm.runtime import BundleRunner, RuntimeOptions
from sncm.steering import smoothed_prior
from sncm.training.checkpoint import Checkpoint, load_checkpoint, model_from_checkpoint, save_checkpoint
from sncm.training.model import ModelConfig, SNCMPolicy
from sncm.training.synthetic import STEER_BY_COMMAND, SyntheticSpec, write_synthetic_dataset


def _random_checkpoint(path: Path) -> Path:
    """A typed checkpoint (``Checkpoint``) of the full-size architecture with random weights; no
    training config (``memory_capacity`` then falls back to the seed's 1000)."""
    torch.manual_seed(0)
    model = SNCMPolicy(ModelConfig()).eval()
    rng = np.random.default_rng(0)
    priors = np.stack([smoothed_prior(rng.normal(mu, sd, 5000)) for mu, sd in STEER_BY_COMMAND.values()])
    ckpt = Checkpoint(
        model=model.state_dict(),
        model_config=model.cfg,
        priors=torch.from_numpy(priors),
        step=0,
        config=None,
        metrics={"note": "random weights (benchmark)"},
    )
    return save_checkpoint(path, ckpt)


def _time(fn: Callable[[], object], seconds: float) -> list[float]:
    """Per-call wall times [s] of ``fn`` over about ``seconds``."""
    times, end = [], time.perf_counter() + seconds
    while time.perf_counter() < end or len(times) < 5:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def _backends(model: SNCMPolicy, bundle: Path, threads: int, int8: bool) -> dict[str, Callable]:
    fp32 = BundleRunner.load(bundle, RuntimeOptions(intra_op_threads=threads))
    runners = {"onnxruntime fp32": fp32}
    if int8:
        runners["onnxruntime int8"] = BundleRunner.load(
            bundle, RuntimeOptions(intra_op_threads=threads, int8=True)
        )

    def torch_act(images, speeds, commands):
        """Perception once, then each sample's commanded branch only: the same work the runner does."""
        with torch.inference_mode():
            feats = model.perception(torch.from_numpy(images), torch.from_numpy(speeds))
            out = torch.empty((len(commands), 3))
            for idx in np.unique(commands):
                sel = torch.from_numpy(commands == idx)
                out[sel] = model.branches[int(idx)](feats[sel])
            return out.numpy()

    out = {"pytorch": torch_act}
    out.update({k: r.act for k, r in runners.items()})
    return out


def _measure(
    backends: dict[str, Callable], batch: int, rounds: int, seconds: float
) -> dict[str, list[float]]:
    rng = np.random.default_rng(batch)
    images = rng.integers(0, 256, size=(batch, *FRAME_SHAPE), dtype=np.uint8)
    speeds = rng.uniform(0, 25, size=(batch, 1)).astype(np.float32)
    commands = rng.integers(0, 4, size=batch)
    for fn in backends.values():  # warm-up: first calls allocate
        fn(images, speeds, commands)
    per_round: dict[str, list[float]] = {k: [] for k in backends}
    for _ in range(rounds):
        for name, fn in backends.items():
            per_round[name].append(
                statistics.median(_time(lambda fn=fn: fn(images, speeds, commands), seconds))
            )
    return per_round


def _report_parity(bundle: Path) -> None:
    m = load_bundle_manifest(bundle)
    p = m.parity
    print(f"parity (tolerance {p.tolerance:g}), largest |ONNX - PyTorch|:")
    for key, g in p.random.items():
        val = (
            f"   validation {p.validation[key].max_abs_diff:.2e} (n={p.validation[key].n_samples})"
            if p.validation
            else ""
        )
        print(f"  {key:<12} random {g.max_abs_diff:.2e} (n={g.n_samples}){val}")
    print(f"  end to end   {p.end_to_end_max_abs_diff:.2e}")
    if m.int8:
        print(
            f"int8 vs fp32 on {m.int8.calibration_frames} frames: steer max |diff| {m.int8.steer_max_abs_diff:.4f}, "
            f"action {m.int8.action_max_abs_diff:.4f}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--checkpoint", type=Path, help="checkpoint to export (default: full-size random weights)"
    )
    ap.add_argument("--val", type=Path, help="validation CIL folder (default: 2 synthetic files)")
    ap.add_argument("--threads", type=int, default=1, help="torch and onnxruntime intra-op threads")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=1.0, help="per backend per round")
    ap.add_argument("--no-int8", action="store_true")
    args = ap.parse_args()
    print(f"machine: {machine.one_line()}", flush=True)
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ckpt = args.checkpoint or _random_checkpoint(tmp / "random.pt")
        val = args.val
        if val is None:
            val = tmp / "val"
            write_synthetic_dataset(val, SyntheticSpec(n_files=2, seed=1))
        t0 = time.perf_counter()
        bundle = export_bundle(ckpt, tmp / "bundle", ExportConfig(val_dir=val, int8=not args.no_int8))
        print(f"export (with{'out' if args.no_int8 else ''} int8) took {time.perf_counter() - t0:.1f} s")
        _report_parity(bundle)
        model = model_from_checkpoint(load_checkpoint(ckpt))
        backends = _backends(model, bundle, args.threads, not args.no_int8)
        print(
            f"\nthreads {args.threads}, {args.rounds} interleaved rounds x {args.seconds:g} s per backend; "
            "median of round medians"
        )
        lat = _measure(backends, 1, args.rounds, args.seconds)
        thr = _measure(backends, 32, args.rounds, args.seconds)
        base_lat, base_thr = statistics.median(lat["pytorch"]), 32 / statistics.median(thr["pytorch"])
        print(
            f"{'backend':<18} {'1-frame latency':>16} {'vs torch':>9} {'batch-32 frames/s':>18} {'vs torch':>9}"
        )
        for name in backends:
            l_ms = statistics.median(lat[name]) * 1e3
            fps = 32 / statistics.median(thr[name])
            print(
                f"{name:<18} {l_ms:>13.2f} ms {base_lat * 1e3 / l_ms:>8.2f}x {fps:>18.1f} {fps / base_thr:>8.2f}x"
            )


if __name__ == "__main__":
    main()
