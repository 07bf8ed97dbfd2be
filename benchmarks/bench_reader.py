"""CIL reader throughput (frames/s): single reads, DataLoader with and without workers, augmentation.

    python benchmarks/bench_reader.py [--files 8] [--batch 64] [--batches 30] [--workers 0 2]

Writes ``--files`` synthetic CIL files (200 frames each, 10.6 MB) to a temp folder and reads them
in the trainer's random order. The files were just written, so they sit in the page cache: these
are CPU-bound figures (h5py + decode + collate); the real 24 GB set on disk adds its read latency.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from sncm import machine
from sncm.training.augment import AugmentConfig
from sncm.training.data import CILDataset, make_loader
from sncm.training.reader import read_steer_by_command
from sncm.training.sampling import StepBatchSampler
from sncm.training.synthetic import SyntheticSpec, write_synthetic_dataset


def _loader_rate(ds: CILDataset, batch: int, batches: int, workers: int) -> float:
    sampler = StepBatchSampler(len(ds), batch, seed=0, stop_step=batches + 2)
    it = iter(make_loader(ds, sampler, workers))
    next(it), next(it)  # start-up (worker spawn, first handles) is not throughput
    t0 = time.perf_counter()
    n = sum(b["image"].shape[0] for b in it)
    return n / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--files", type=int, default=8)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--batches", type=int, default=30)
    p.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    args = p.parse_args()
    print(f"machine: {machine.one_line()}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        write_synthetic_dataset(Path(tmp), SyntheticSpec(n_files=args.files, seed=0, quirks=True))
        plain, aug = CILDataset(tmp), CILDataset(tmp, augment=AugmentConfig())
        print(
            f"{len(plain)} frames in {args.files} files (page cache warm); batch {args.batch}, {args.batches} batches"
        )
        order = np.random.default_rng(0).permutation(len(plain))[:1000]
        t0 = time.perf_counter()
        for i in order:
            plain[int(i)]
        print(
            f"  ds[i], random order, one process        {len(order) / (time.perf_counter() - t0):8.0f} frames/s"
        )
        for w in args.workers:
            print(
                f"  DataLoader, workers={w}                    {_loader_rate(plain, args.batch, args.batches, w):8.0f} frames/s"
            )
        for w in args.workers:
            print(
                f"  DataLoader + augmentation, workers={w}     {_loader_rate(aug, args.batch, args.batches, w):8.0f} frames/s"
            )
        t0 = time.perf_counter()
        read_steer_by_command(tmp)
        print(
            f"  targets only (priors), whole set        {len(plain) / (time.perf_counter() - t0):8.0f} frames/s"
        )


if __name__ == "__main__":
    main()
