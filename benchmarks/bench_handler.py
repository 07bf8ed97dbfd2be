"""The service's own Python per request, with the graphs stubbed out (issue 23's lone-client work).

    .venv/bin/python benchmarks/bench_handler.py [--bundle DIR] [--n 3000] [--repeats 5]

In one process pinned to CPU 0, against a real ``DataPlane`` (its batcher, monitor and metrics) whose
runner's graphs answer at once with fixed arrays: sequential one-frame requests through

1. ``DataPlane.infer`` (the batcher's hand-off, routing, consistency, the monitor's bookkeeping), and
2. the gRPC ``ModelInfer`` handler as ``grpc.aio`` calls it (bytes in: decode, validate, infer,
   build and serialise the response; grpc.aio's own machinery and the socket are not in it),

and the real graphs alone (``BundleRunner.act_full``) for scale. Prints µs per request, best and
median over the repeats (the machine may be shared: the best is the least disturbed).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np

from sncm import machine

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bundle", type=Path, default=REPO / "benchmarks/results/nocrash/policy_v2/bundle")
    p.add_argument("--n", type=int, default=3000, help="requests per repeat")
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {0})
    import uvloop
    from prometheus_client import CollectorRegistry

    from sncm.grpc_v2 import INFERENCE_SERVICE, messages
    from sncm.runtime import BundleRunner, RuntimeOptions
    from sncm.service import grpc_server
    from sncm.service.dataplane import DataPlane
    from sncm.service.schemas import Frames
    from sncm.service.settings import Settings

    print(f"machine: {machine.one_line()}", flush=True)
    policy = BundleRunner.load(args.bundle, RuntimeOptions(1, 1, backend="onnxruntime"))
    plane = DataPlane(Settings(bundle=args.bundle, threads=1), CollectorRegistry(), policy=policy)
    plane.start()
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (1, 88, 200, 3), dtype=np.uint8)
    speed, commands = np.array([5.0], np.float32), [np.array([c]) for c in range(4)]
    t = messages["ModelInferRequest"].InferInputTensor
    raws = [
        messages["ModelInferRequest"](
            model_name="sncm",
            inputs=[
                t(name="image", datatype="UINT8", shape=[1, 88, 200, 3]),
                t(name="speed", datatype="FP32", shape=[1, 1]),
                t(name="command", datatype="INT32", shape=[1]),
            ],
            raw_input_contents=[image.tobytes(), speed.tobytes(), np.int32(2 + c).tobytes()],
        ).SerializeToString()
        for c in range(4)
    ]
    gate = grpc_server.CallGate(64, 1 << 24)
    servicer = grpc_server.InferenceServicer(plane)
    model_infer = grpc_server._handler(plane, INFERENCE_SERVICE, "ModelInfer", servicer.ModelInfer, gate)
    call, serialise = model_infer.unary_unary, model_infer.response_serializer

    def graphs(i):
        policy.act_full(image, speed, commands[i % 4])

    async def infer(i):
        await plane.infer(Frames(image.copy(), speed.copy(), commands[i % 4], []))

    async def grpc_call(i):
        serialise(await call(raws[i % 4], None))

    async def timed(fn, is_async):
        out = []
        for _ in range(args.repeats):
            for i in range(50):  # warm-up
                await fn(i) if is_async else fn(i)
            t0 = time.perf_counter()
            for i in range(args.n):
                await fn(i) if is_async else fn(i)
            out.append(1e6 * (time.perf_counter() - t0) / args.n)
        return out

    async def run():
        rows = [("graphs alone (BundleRunner.act_full)", await timed(graphs, False))]
        real = policy.act_full
        fixed = (np.zeros((1, 3), np.float32), np.zeros(1, np.float32) if policy.speed_output else None)
        policy.act_full = lambda im, sp, c: (fixed[0].copy(), None if fixed[1] is None else fixed[1].copy())
        try:
            rows.append(("DataPlane.infer, graphs stubbed", await timed(infer, True)))
            rows.append(("gRPC ModelInfer handler, graphs stubbed", await timed(grpc_call, True)))
        finally:
            policy.act_full = real
        for name, us in rows:
            print(f"{name:42s} best {min(us):7.1f} µs  median {statistics.median(us):7.1f} µs per request")

    try:
        uvloop.run(run())
    finally:
        plane.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
