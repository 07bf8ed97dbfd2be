"""sncm-serve under load: /act over loopback against a bare loop of the same bundle runner.

    .venv/bin/python benchmarks/bench_service.py [--bundle DIR] [--seconds 5] [--clients 1 8 32]
    .venv/bin/python benchmarks/bench_service.py --grpc --pin --clients 1 16 --no-json   # issue 23's figures

Without ``--bundle`` it exports one from a freshly initialised full-size checkpoint (feature_dim 512;
needs torch, which only this set-up step uses). Then, in one run:

1. the bare loop: ``sncm.runtime.BundleRunner.act`` (what the service runs) in this process, no HTTP, one frame per call
   (and batches of 8 and 32 for reference): frames/s, per-call p50/p99, CPU-seconds per 1000 frames;
2. ``sncm-serve`` as its own process, and a load generator as another process (asyncio, one
   keep-alive HTTP/1.1 connection per client, the binary /act form with raw frames; also the JSON
   base64 form at 8 clients) for each client count: requests/s, p50/p99 latency, the server's
   CPU-seconds per 1000 requests (from /proc/<pid>/stat), mean micro-batch size (from /metrics).

``--grpc``: the server also listens for the Open Inference Protocol over gRPC and every client count
is driven over it too (one HTTP/2 channel per client, unary ``ModelInfer`` with the frame in
``raw_input_contents``, the message serialised once before the clock starts). ``--pin``: the bare
loop and the server on CPU 0, the load generator on CPU 1 (``os.sched_setaffinity``, as ``taskset``),
so the client's own work does not land in the server's figures.

Ratios (server / bare, same run) are the figures to read; the machine may be shared, so absolute
numbers move between runs. Output: a table on stdout, and JSON with ``--out``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from sncm import machine

REPO = Path(__file__).resolve().parents[1]
CLK_TCK = os.sysconf("SC_CLK_TCK")
WARMUP_S = 1.0  # [s] per level, not measured


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process [s], from /proc/<pid>/stat (fields 14 and 15)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def make_bundle(out: Path) -> Path:
    """Export a bundle from a freshly initialised full-size policy (random weights, smoothed priors)."""
    import torch

    from sncm.export import ExportConfig, export_bundle
    from sncm.steering import smoothed_prior
    from sncm.training.checkpoint import Checkpoint, save_checkpoint
    from sncm.training.config import DataConfig, TrainConfig
    from sncm.training.loss import LossConfig
    from sncm.training.model import ModelConfig, SNCMPolicy

    torch.manual_seed(0)
    model = SNCMPolicy(ModelConfig()).eval()
    rng = np.random.default_rng(0)
    means = (0.0, -0.45, 0.45, 0.0)
    priors = np.stack([smoothed_prior(np.clip(rng.normal(m, 0.15, 5000), -1, 1)) for m in means])
    ckpt = out / "init.pt"
    config = TrainConfig(
        data=DataConfig(train_dir=out),
        out_dir=out,
        steps=1,
        model=model.cfg,
        loss=LossConfig(memory_capacity=1000),
    )
    save_checkpoint(
        ckpt,
        Checkpoint(
            model=model.state_dict(),
            model_config=model.cfg,
            priors=torch.from_numpy(priors),
            step=0,
            config=config,
        ),
    )
    return export_bundle(ckpt, out / "bundle", ExportConfig(version="bench-init", force=True))


def frames(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, 88, 200, 3), dtype=np.uint8)


# -- bare loop: the bundle runner the service uses, called directly -----------------------------
def bare_loop(runner, batch: int, seconds: float) -> dict:
    imgs = frames(64)
    lat, n, i = [], 0, 0

    def step(k):
        idx = np.arange(k, k + batch) % len(imgs)
        return runner.act(imgs[idx], np.full(batch, 5.0, np.float32), np.full(batch, k % 4))

    end = time.perf_counter() + WARMUP_S
    while time.perf_counter() < end:
        step(i)
        i += 1
    c0, t0 = time.process_time(), time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        s = time.perf_counter()
        step(i)
        lat.append(time.perf_counter() - s)
        i += 1
        n += batch
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "batch": batch,
        "frames_per_s": n / wall,
        "p50_ms": 1000 * float(np.quantile(lat, 0.5)),
        "p99_ms": 1000 * float(np.quantile(lat, 0.99)),
        "cpu_s_per_1000": 1000 * cpu / n,
    }


# -- load generator (runs as its own process: `bench_service.py --loadgen ...`) -----------------
async def _client(host, port, reqs, deadline, warm_until, lat, errors):
    reader, writer = await asyncio.open_connection(host, port)
    k = 0
    try:
        while (now := time.perf_counter()) < deadline:
            t0 = now
            writer.write(reqs[k % len(reqs)])
            k += 1
            head = await reader.readuntil(b"\r\n\r\n")
            length = 0
            for line in head.split(b"\r\n"):
                if line[:15].lower() == b"content-length:":
                    length = int(line[15:])
            await reader.readexactly(length)
            if not head.startswith(b"HTTP/1.1 200"):
                errors.append(head.split(b"\r\n", 1)[0].decode())
            if t0 >= warm_until:
                lat.append(time.perf_counter() - t0)
    finally:
        writer.close()


GRPC_METHOD = "/inference.GRPCInferenceService/ModelInfer"


async def _grpc_client(host, port, reqs, deadline, warm_until, lat, errors):
    import grpc

    async with grpc.aio.insecure_channel(f"{host}:{port}") as channel:
        call = channel.unary_unary(GRPC_METHOD)  # bytes in, bytes out: no client-side (de)serialising
        k = 0
        while (now := time.perf_counter()) < deadline:
            t0 = now
            try:
                await call(reqs[k % len(reqs)])
            except grpc.aio.AioRpcError as exc:
                errors.append(exc.code().name)
            k += 1
            if t0 >= warm_until:
                lat.append(time.perf_counter() - t0)


def _requests(form: str) -> list[bytes]:
    import base64

    out = []
    for i, f in enumerate(frames(16, seed=1)):
        cmd = ("follow_lane", "left", "right", "straight")[i % 4]
        if form == "grpc":
            from sncm.grpc_v2 import messages

            m = messages["ModelInferRequest"]
            t = m.InferInputTensor
            req = m(
                model_name="sncm",
                inputs=[
                    t(name="image", datatype="UINT8", shape=[1, 88, 200, 3]),
                    t(name="speed", datatype="FP32", shape=[1, 1]),
                    t(name="command", datatype="INT32", shape=[1]),
                ],
                raw_input_contents=[
                    f.tobytes(),
                    np.float32(5.0).tobytes(),
                    np.int32(2 + i % 4).tobytes(),  # CIL codes 2-5
                ],
            )
            out.append(req.SerializeToString())
            continue
        if form == "binary":
            body = f.tobytes()
            head = f"POST /act?speed=5.0&command={cmd} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/octet-stream\r\n"
        else:
            body = json.dumps(
                {"image": base64.b64encode(f.tobytes()).decode(), "speed": 5.0, "command": cmd}
            ).encode()
            head = "POST /act HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        out.append((head + f"Content-Length: {len(body)}\r\n\r\n").encode() + body)
    return out


def loadgen_main(args) -> None:
    if args.pin:
        os.sched_setaffinity(0, {1})
    reqs = _requests(args.form)
    client = _grpc_client if args.form == "grpc" else _client
    lat: list[float] = []
    errors: list[str] = []

    async def run():
        start = time.perf_counter()
        warm, deadline = start + WARMUP_S, start + WARMUP_S + args.seconds
        await asyncio.gather(
            *(
                client("127.0.0.1", args.port, reqs, deadline, warm, lat, errors)
                for _ in range(args.clients[0])
            )
        )

    asyncio.run(run())
    print(json.dumps({"latencies": lat, "errors": errors[:5], "n_errors": len(errors)}))


# -- orchestration ------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def metric_sum(text: str, name: str) -> float:
    return sum(float(line.split()[-1]) for line in text.splitlines() if line.startswith(name + " "))


def start_server(
    bundle: Path,
    port: int,
    threads: int,
    max_wait_ms: float,
    backend: str = "onnxruntime",
    int8: bool = False,
    grpc_port: int | None = None,
    pin: bool = False,
) -> subprocess.Popen:
    import httpx

    env = {k: v for k, v in os.environ.items() if not k.startswith("SNCM_")}
    env.update(SNCM_LOG_LEVEL="warning", OMP_NUM_THREADS=str(threads))
    serve = Path(sys.executable).parent / "sncm-serve"
    proc = subprocess.Popen(
        [
            str(serve),
            "--bundle",
            str(bundle),
            "--port",
            str(port),
            "--threads",
            str(threads),
            "--max-batch-size",
            "32",
            "--max-wait-ms",
            str(max_wait_ms),
            "--backend",
            backend,
            "--int8",
            "true" if int8 else "false",
            *(["--grpc-port", str(grpc_port)] if grpc_port else []),
        ],
        env=env,
        preexec_fn=(lambda: os.sched_setaffinity(0, {0})) if pin else None,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/v2/health/ready").status_code == 200:
                return proc
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    proc.kill()
    raise SystemExit("sncm-serve did not become ready")


def serve_level(proc, port, clients, seconds, form, target_port=None, pin=False) -> dict:
    """One load level; ``port`` is the HTTP port (metrics), ``target_port`` the port driven (gRPC's)."""
    import httpx

    m0 = httpx.get(f"http://127.0.0.1:{port}/metrics").text
    cmd = [
        sys.executable,
        __file__,
        "--loadgen",
        "--port",
        str(target_port or port),
        *(["--pin"] if pin else []),
        "--clients",
        str(clients),
        "--seconds",
        str(seconds),
        "--form",
        form,
    ]
    gen = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    time.sleep(WARMUP_S)
    c0 = cpu_seconds(proc.pid)
    out, _ = gen.communicate(timeout=seconds * 3 + 60)
    c1 = cpu_seconds(proc.pid)  # includes the drain of the last requests: a slight overcount
    m1 = httpx.get(f"http://127.0.0.1:{port}/metrics").text
    res = json.loads(out)
    lat = np.array(res["latencies"])
    frames_ = metric_sum(m1, "sncm_batch_size_frames_sum") - metric_sum(m0, "sncm_batch_size_frames_sum")
    batches = metric_sum(m1, "sncm_batch_size_frames_count") - metric_sum(m0, "sncm_batch_size_frames_count")
    return {
        "form": form,
        "clients": clients,
        "requests": len(lat),
        "requests_per_s": len(lat) / seconds,
        "p50_ms": 1000 * float(np.quantile(lat, 0.5)),
        "p99_ms": 1000 * float(np.quantile(lat, 0.99)),
        "server_cpu_s_per_1000": 1000 * (c1 - c0) / max(len(lat), 1),
        "mean_batch": frames_ / max(batches, 1),
        "errors": res["n_errors"],
    }


VARIANTS = {  # name -> (backend, int8)
    "onnxruntime": ("onnxruntime", False),
    "onnxruntime-int8": ("onnxruntime", True),
    "openvino": ("openvino", False),
    "openvino-int8": ("openvino", True),
}


def run_variant(name: str, bundle: Path, args) -> dict:
    from sncm.runtime import BundleRunner, RuntimeOptions

    backend, int8 = VARIANTS[name]
    runner = BundleRunner.load(
        bundle, RuntimeOptions(intra_op_threads=args.threads, backend=backend, int8=int8)
    )
    mask = os.sched_getaffinity(0)
    if args.pin:
        os.sched_setaffinity(0, {0})  # the bare loop on the server's core
    try:
        bare = [bare_loop(runner, b, args.seconds) for b in (1, 8, 32)]
    finally:
        os.sched_setaffinity(0, mask)
    info = {"backend": runner.backend_label, "int8": runner.int8, "parity": runner.backend_parity}
    del runner
    port, gport = free_port(), (free_port() if args.grpc else None)
    proc = start_server(bundle, port, args.threads, args.max_wait_ms, backend, int8, gport, args.pin)
    try:
        levels = []
        for c in args.clients:
            levels.append(serve_level(proc, port, c, args.seconds, "binary", pin=args.pin))
            if args.grpc:
                levels.append(serve_level(proc, port, c, args.seconds, "grpc", gport, args.pin))
        if not args.no_json:
            levels.append(serve_level(proc, port, 8, args.seconds, "json", pin=args.pin))
    finally:
        proc.terminate()
        proc.wait(10)
    return {"variant": name, **info, "bare": bare, "served": levels}


def print_variant(v: dict, ref: dict) -> None:
    base = v["bare"][0]
    print(f"\n== {v['variant']} ({v['backend']}{', int8 graphs' if v['int8'] else ''}; parity {v['parity']})")
    print("bare loop: BundleRunner.act (same bundle, this process, no HTTP)")
    print(f"{'batch':>5} {'frames/s':>9} {'p50 ms':>7} {'p99 ms':>7} {'CPU s/1000':>10} {'vs ref':>7}")
    for b, rb in zip(v["bare"], ref["bare"], strict=True):
        print(
            f"{b['batch']:>5} {b['frames_per_s']:>9.1f} {b['p50_ms']:>7.2f} {b['p99_ms']:>7.2f} "
            f"{b['cpu_s_per_1000']:>10.2f} {b['frames_per_s'] / rb['frames_per_s']:>7.2f}"
        )
    print(
        "sncm-serve over loopback: /act (binary, json) and gRPC ModelInfer (load generator in its own process)"
    )
    print(
        f"{'form':>6} {'clients':>7} {'req/s':>8} {'vs b1':>6} {'vs b32':>6} {'p50 ms':>7} {'p99 ms':>7} "
        f"{'CPU s/1000':>10} {'vs b1':>6} {'batch':>5} {'errors':>6}"
    )
    b32 = v["bare"][2]
    for r in v["served"]:
        print(
            f"{r['form']:>6} {r['clients']:>7} {r['requests_per_s']:>8.1f} "
            f"{r['requests_per_s'] / base['frames_per_s']:>6.2f} {r['requests_per_s'] / b32['frames_per_s']:>6.2f} "
            f"{r['p50_ms']:>7.2f} {r['p99_ms']:>7.2f} {r['server_cpu_s_per_1000']:>10.2f} "
            f"{r['server_cpu_s_per_1000'] / base['cpu_s_per_1000']:>6.2f} {r['mean_batch']:>5.1f} {r['errors']:>6}"
        )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--bundle", type=Path, help="bundle to serve (default: export one from a fresh checkpoint)"
    )
    p.add_argument("--seconds", type=float, default=5.0, help="measured seconds per level [s]")
    p.add_argument("--clients", type=int, nargs="+", default=[1, 8, 32], help="concurrent keep-alive clients")
    p.add_argument("--threads", type=int, default=1, help="intra-op threads, server and bare loop alike")
    p.add_argument(
        "--max-wait-ms", type=float, default=0.0, help="the server's micro-batch wait [ms] (its default: 0)"
    )
    p.add_argument(
        "--variants",
        nargs="+",
        default=["onnxruntime"],
        choices=sorted(VARIANTS),
        help="backend and graph variants to run, each against its own bare loop (first = reference)",
    )
    p.add_argument("--no-json", action="store_true", help="skip the JSON base64 level")
    p.add_argument("--grpc", action="store_true", help="also drive every client count over gRPC ModelInfer")
    p.add_argument(
        "--pin",
        action="store_true",
        help="bare loop and server on CPU 0, load generator on CPU 1 (needs 2 CPUs)",
    )
    p.add_argument("--out", type=Path, help="write the figures as JSON here")
    p.add_argument("--loadgen", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, help=argparse.SUPPRESS)
    p.add_argument("--form", default="binary", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.loadgen:  # its stdout is the JSON the parent reads: nothing else may be printed there
        loadgen_main(args)
        return 0
    if args.pin and not {0, 1} <= os.sched_getaffinity(0):
        print(f"--pin needs CPUs 0 and 1, this process may use {sorted(os.sched_getaffinity(0))}: not pinned")
        args.pin = False
    print(f"machine: {machine.one_line()}", flush=True)
    tmp = tempfile.TemporaryDirectory(prefix="sncm-bench-")
    bundle = args.bundle or make_bundle(Path(tmp.name))
    machine_info = machine.describe()
    print(
        f"bundle {bundle}; {machine.one_line()}; {args.seconds:g} s per level; intra-op threads {args.threads}; "
        f"max wait {args.max_wait_ms:g} ms"
    )
    results = [run_variant(name, bundle, args) for name in args.variants]
    for v in results:
        print_variant(v, results[0])
    print(
        "\n'vs b1' / 'vs b32' = server / the same variant's bare loop at batch 1 / 32; 'vs ref' = bare loop / "
        f"the first variant's ({results[0]['variant']}). Same run, same machine; it may be shared."
    )
    if args.out:
        args.out.write_text(
            json.dumps(
                {
                    "machine": machine_info,
                    "bundle": str(bundle),
                    "seconds": args.seconds,
                    "threads": args.threads,
                    "max_wait_ms": args.max_wait_ms,
                    "pinned": args.pin,
                    "variants": results,
                },
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
