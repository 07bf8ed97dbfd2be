"""Liveness while sncm-serve is saturated with the largest requests it accepts (issue 13).

    .venv/bin/python benchmarks/bench_liveness.py --bundle DIR [--seconds 10] [--clients 4]

``--clients`` load generators (threads, keep-alive) post, back to back, each of these forms at its
largest accepted size: OIP binary (64 frames), OIP JSON (1 frame of nested lists, its limit; and
64 frames, 15 MB, which is refused before parsing),
/act/batch JSON base64 (64 raw frames), and /act with a PNG at the encoded-frame limit. Meanwhile
a prober sends ``GET /v2/health/live`` every 20 ms on its own connection and records each
answer's latency. Prints, per form, the probe's p50 / p99 / max [ms] and the load's requests/s.
The target: every probe answered within 50 ms.
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_service import free_port, start_server  # noqa: E402

from sncm import machine

FRAMES = 64


def _bodies() -> dict[str, tuple[str, bytes, dict]]:
    rng = np.random.default_rng(0)
    imgs = rng.integers(0, 256, (FRAMES, 88, 200, 3), dtype=np.uint8)
    head = {
        "inputs": [
            {
                "name": "image",
                "datatype": "UINT8",
                "shape": [FRAMES, 88, 200, 3],
                "parameters": {"binary_data_size": imgs.nbytes},
            },
            {"name": "speed", "datatype": "FP32", "shape": [FRAMES, 1], "data": [3.0] * FRAMES},
            {"name": "command", "datatype": "INT32", "shape": [FRAMES], "data": [3] * FRAMES},
        ]
    }
    h = json.dumps(head).encode()
    oip_bin = (
        "/v2/models/sncm/infer",
        h + imgs.tobytes(),
        {"Content-Type": "application/octet-stream", "Inference-Header-Content-Length": str(len(h))},
    )
    j = json.loads(json.dumps(head))
    j["inputs"][0].pop("parameters")
    j["inputs"][0]["data"] = imgs[:1].tolist()  # the JSON form's largest: one frame (320 KiB)
    for i, n in ((0, [1, 88, 200, 3]), (1, [1, 1]), (2, [1])):
        j["inputs"][i]["shape"] = n
    j["inputs"][1]["data"], j["inputs"][2]["data"] = [3.0], [3]
    body = json.dumps(j, separators=(",", ":")).encode()
    oip_json = ("/v2/models/sncm/infer", body, {"Content-Type": "application/json"})
    big = dict(j)
    big["inputs"] = [dict(x) for x in j["inputs"]]
    big["inputs"][0]["data"] = imgs.tolist()
    huge = json.dumps(big, separators=(",", ":")).encode()  # 64 frames in 15 MB: refused before parsing
    oip_json_huge = ("/v2/models/sncm/infer", huge, {"Content-Type": "application/json"})
    frames = [{"image": base64.b64encode(f.tobytes()).decode(), "speed": 3.0, "command": 3} for f in imgs]
    batch = ("/act/batch", json.dumps({"frames": frames}).encode(), {"Content-Type": "application/json"})
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(imgs[0]).save(buf, format="PNG", compress_level=0)
    png = ("/act?speed=3&command=left", buf.getvalue(), {"Content-Type": "image/png"})
    return {
        "oip binary x64": oip_bin,
        "oip json x1": oip_json,
        "oip json x64 (refused)": oip_json_huge,
        "act/batch base64 x64": batch,
        "act png": png,
    }


def run_form(url: str, form: tuple[str, bytes, dict], clients: int, seconds: float) -> dict:
    path, body, headers = form
    stop = time.perf_counter() + seconds
    done, codes = [0], {}

    def load():
        with httpx.Client(base_url=url, timeout=60) as c:
            while time.perf_counter() < stop:
                r = c.post(path, content=body, headers=headers)
                codes[r.status_code] = codes.get(r.status_code, 0) + 1
                done[0] += 1

    workers = [threading.Thread(target=load) for _ in range(clients)]
    for w in workers:
        w.start()
    lat = []
    with httpx.Client(base_url=url, timeout=10) as probe:
        time.sleep(0.5)
        while time.perf_counter() < stop:
            t0 = time.perf_counter()
            probe.get("/v2/health/live")
            lat.append(time.perf_counter() - t0)
            time.sleep(0.02)
    for w in workers:
        w.join()
    lat_ms = 1000 * np.array(lat)
    return {
        "requests_per_s": done[0] / seconds,
        "status_codes": codes,
        "live_p50_ms": float(np.percentile(lat_ms, 50)),
        "live_p99_ms": float(np.percentile(lat_ms, 99)),
        "live_max_ms": float(lat_ms.max()),
        "probes": len(lat),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bundle", type=Path, required=True)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--clients", type=int, default=4)
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    print(f"machine: {machine.one_line()}", flush=True)
    port = free_port()
    proc = start_server(args.bundle, port, 1, 0.0)
    url = f"http://127.0.0.1:{port}"
    results = {}
    try:
        for name, form in _bodies().items():
            results[name] = r = run_form(url, form, args.clients, args.seconds)
            print(
                f"{name:>22}: load {r['requests_per_s']:7.1f} req/s {r['status_codes']}; live p50 {r['live_p50_ms']:.1f} "
                f"p99 {r['live_p99_ms']:.1f} max {r['live_max_ms']:.1f} ms ({r['probes']} probes)"
            )
    finally:
        proc.terminate()
        proc.wait(10)
    if args.out:
        args.out.write_text(json.dumps({"machine": machine.describe(), **results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
