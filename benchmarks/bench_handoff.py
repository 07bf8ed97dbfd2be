"""What the micro-batcher's thread hand-off costs one request (the lone-client path, issue 14).

    .venv/bin/python benchmarks/bench_handoff.py [--bundle DIR] [--n 1000]

From an asyncio (uvloop) event loop, ``n`` sequential one-frame jobs three ways: through
``MicroBatcher`` (the service's path: queue, worker thread, future back to the loop), inline on
the loop, and through ``asyncio.to_thread``; once with the bundle's real graphs as the job and once
with an empty job (the hand-off alone). Prints ms per job.
"""

from __future__ import annotations

import argparse
import asyncio
import time
from pathlib import Path

import numpy as np
import uvloop

from sncm import machine
from sncm.runtime import BundleRunner, RuntimeOptions, parity_frames
from sncm.service.batcher import BatcherConfig, MicroBatcher


async def measure(fn, n: int) -> tuple[float, float, float]:
    b = MicroBatcher(fn, BatcherConfig())
    b.start()
    for _ in range(50):
        await b.submit(None, 1)
    t = time.perf_counter()
    for _ in range(n):
        await b.submit(None, 1)
    via = (time.perf_counter() - t) / n
    b.stop()
    t = time.perf_counter()
    for _ in range(n):
        fn([1])
    inline = (time.perf_counter() - t) / n
    t = time.perf_counter()
    for _ in range(n):
        await asyncio.to_thread(fn, [1])
    return via, inline, (time.perf_counter() - t) / n


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bundle", type=Path, default=Path("runs/recipe/sncm_bundle"))
    p.add_argument("--n", type=int, default=1000)
    args = p.parse_args(argv)
    print(f"machine: {machine.one_line()}", flush=True)
    runner = BundleRunner.load(args.bundle, RuntimeOptions())
    im, sp = parity_frames(1)
    cmd = np.zeros(1, int)

    def graphs(jobs):
        return [runner.act(im, sp, cmd) for _ in jobs]

    def empty(jobs):
        return [None for _ in jobs]

    async def run():
        for name, fn in (("graphs", graphs), ("empty job", empty)):
            via, inline, to_thread = await measure(fn, args.n)
            print(
                f"{name:>10}: via the batcher {via * 1e3:.3f} ms, inline {inline * 1e3:.3f} ms, "
                f"asyncio.to_thread {to_thread * 1e3:.3f} ms  (hand-off: {(via - inline) * 1e3:+.3f} ms)"
            )

    uvloop.run(run())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
