"""Soak: sncm-serve at a steady rate for minutes, mixed forms, some bad requests, reloads midway.

    .venv/bin/python benchmarks/soak_service.py --bundle DIR [--seconds 600] [--rate 150] [--reloads 3]

A paced load generator (one keep-alive connection per worker thread) sends ``--rate`` requests per
second: 60 % binary raw frames, 20 % JSON base64, 10 % PNG bodies, 10 % bad requests (garbage
bodies, unknown commands, NaN speeds). At half time it reloads the bundle ``--reloads`` times in a
row (POST /admin/reload), sampling the server's RSS after each. Prints, per 30 s window: requests/s,
p50 / p99 of good requests, errors on good requests, bad requests not answered 4xx, RSS; then the
RSS growth after warm-up and the memory each reload left behind.
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_service import free_port  # noqa: E402

from sncm import machine

TOKEN = "soak-token-0123456789abcdef"
WINDOW_S = 30.0


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def requests_mix(seed: int = 0) -> list[tuple[bool, str, bytes, dict]]:
    """(good?, path, body, headers) in the mix's proportions."""
    from PIL import Image

    rng = np.random.default_rng(seed)
    out = []
    for i in range(20):
        f = rng.integers(0, 256, (88, 200, 3), dtype=np.uint8)
        cmd = ("follow_lane", "left", "right", "straight")[i % 4]
        raw = {"Content-Type": "application/octet-stream"}
        agent = f"soak-{i % 4}"
        out += [(True, f"/act?speed=4&command={cmd}&agent_id={agent}", f.tobytes(), raw)] * 6
        body = json.dumps({"image": base64.b64encode(f.tobytes()).decode(), "speed": 4.0, "command": cmd})
        out += [(True, "/act", body.encode(), {"Content-Type": "application/json"})] * 2
        buf = io.BytesIO()
        Image.fromarray(f).save(buf, format="PNG")
        out.append((True, f"/act?speed=4&command={cmd}", buf.getvalue(), {"Content-Type": "image/png"}))
        bad = [
            ("/act?speed=4&command=left", b"\x00garbage", raw),
            ("/act?speed=nan&command=left", f.tobytes(), raw),
            ("/act?speed=4&command=sideways", f.tobytes(), raw),
            ("/act", b'{"image": "!!", "speed": 1, "command": 3}', {"Content-Type": "application/json"}),
        ][i % 4]
        out.append((False, *bad))
    order = rng.permutation(len(out))
    return [out[k] for k in order]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bundle", type=Path, required=True)
    p.add_argument("--seconds", type=float, default=600.0)
    p.add_argument("--rate", type=float, default=150.0, help="requests per second, all workers together")
    p.add_argument("--workers", type=int, default=4)
    p.add_argument("--reloads", type=int, default=3)
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    print(f"machine: {machine.one_line()}", flush=True)
    proc, url = start_server(args.bundle)
    records, rss, reload_rss = drive(proc, url, args)
    proc.terminate()
    proc.wait(15)
    windows, growth = report(records, rss, reload_rss, args)
    if args.out:
        args.out.write_text(
            json.dumps(
                {
                    "machine": machine.describe(),
                    "windows": windows,
                    "rss": rss,
                    "reload_rss": reload_rss,
                    "growth_pct_without_reloads": growth,
                },
                indent=1,
            )
        )
    return 0


def start_server(bundle: Path) -> tuple[subprocess.Popen, str]:
    """``sncm-serve`` on a free loopback port with the admin token, once ready."""
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("SNCM_")}
    env.update(SNCM_LOG_LEVEL="warning", SNCM_ADMIN_TOKEN=TOKEN, OMP_NUM_THREADS="1")
    serve = Path(sys.executable).parent / "sncm-serve"
    proc = subprocess.Popen([str(serve), "--bundle", str(bundle), "--port", str(port)], env=env)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(url + "/v2/health/ready").status_code == 200:
                break
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            proc.kill()
            raise SystemExit("sncm-serve did not become ready")
        time.sleep(0.2)
    return proc, url


def drive(proc: subprocess.Popen, url: str, args) -> tuple[list, list, list]:
    """The paced request mix from ``args.workers`` threads for ``args.seconds``, with the reloads half-way;
    (t, good, status, latency) records, RSS samples and RSS around the reloads."""
    mix = requests_mix()
    records: list[tuple[float, bool, int, float]] = []  # (t, good, status, latency)
    lock = threading.Lock()
    t_start = time.perf_counter()
    stop = t_start + args.seconds
    interval = args.workers / args.rate

    def worker(k: int) -> None:
        i, nxt = k, time.perf_counter() + k * interval / args.workers
        with httpx.Client(base_url=url, timeout=30) as c:
            while (now := time.perf_counter()) < stop:
                if now < nxt:
                    time.sleep(nxt - now)
                nxt += interval
                good, path, body, headers = mix[i % len(mix)]
                i += args.workers
                t0 = time.perf_counter()
                try:
                    status = c.post(path, content=body, headers=headers).status_code
                except httpx.HTTPError:
                    status = -1
                with lock:
                    records.append((t0 - t_start, good, status, time.perf_counter() - t0))

    rss: list[tuple[float, float]] = []
    reload_rss: list[float] = []
    threads = [threading.Thread(target=worker, args=(k,), daemon=True) for k in range(args.workers)]
    for t in threads:
        t.start()
    reloaded = False
    while time.perf_counter() < stop:
        time.sleep(1.0)
        now = time.perf_counter() - t_start
        rss.append((now, rss_mb(proc.pid)))
        if not reloaded and now >= args.seconds / 2:
            reloaded = True
            reload_rss.append(rss_mb(proc.pid))
            with httpx.Client(base_url=url, timeout=120) as c:
                for _ in range(args.reloads):
                    r = c.post("/admin/reload", headers={"Authorization": f"Bearer {TOKEN}"})
                    assert r.status_code == 200, r.text
                    time.sleep(1.0)
                    reload_rss.append(rss_mb(proc.pid))
    for t in threads:
        t.join(60)

    return records, rss, reload_rss


def report(records: list, rss: list, reload_rss: list, args) -> tuple[list[dict], float]:
    """Per-window rates, latencies, errors and RSS, printed; (windows, RSS growth % without reloads)."""
    rec = np.array([(t, g, s, lat) for t, g, s, lat in records], dtype=float)
    print(
        f"soak: {args.seconds:g} s at {args.rate:g} req/s target, {args.workers} workers; bundle {args.bundle}"
    )
    print(
        f"{'window':>9} {'req/s':>7} {'p50 ms':>7} {'p99 ms':>7} {'good errors':>11} {'bad not 4xx':>11} {'RSS MB':>7}"
    )
    windows = []
    for w0 in np.arange(0, args.seconds, WINDOW_S):
        sel = rec[(rec[:, 0] >= w0) & (rec[:, 0] < w0 + WINDOW_S)]
        good = sel[sel[:, 1] == 1]
        bad = sel[sel[:, 1] == 0]
        lat = 1000 * good[:, 3]
        r_w = [m for t, m in rss if w0 <= t < w0 + WINDOW_S]
        row = {
            "t0": float(w0),
            "requests_per_s": len(sel) / WINDOW_S,
            "p50_ms": float(np.percentile(lat, 50)) if len(lat) else None,
            "p99_ms": float(np.percentile(lat, 99)) if len(lat) else None,
            "good_errors": int((good[:, 2] != 200).sum()),
            "bad_not_4xx": int(((bad[:, 2] < 400) | (bad[:, 2] >= 500)).sum()),
            "rss_mb": float(np.mean(r_w)) if r_w else None,
        }
        windows.append(row)
        print(
            f"{w0:>5.0f}-{w0 + WINDOW_S:<3.0f} {row['requests_per_s']:>7.1f} {row['p50_ms'] or 0:>7.2f} "
            f"{row['p99_ms'] or 0:>7.2f} {row['good_errors']:>11} {row['bad_not_4xx']:>11} {row['rss_mb'] or 0:>7.1f}"
        )
    warm = [m for t, m in rss if WINDOW_S <= t < args.seconds / 2]
    before_reload = [m for t, m in rss if t < args.seconds / 2][-1]
    end = np.mean([m for t, m in rss[-10:]])
    growth = 100 * (before_reload - warm[0]) / warm[0] if warm else float("nan")
    print(
        f"RSS after warm-up {warm[0] if warm else float('nan'):.1f} MB, before the reloads {before_reload:.1f} MB "
        f"({growth:+.2f} % without reloads); at the end {end:.1f} MB"
    )
    print("RSS around the reloads [MB]: " + " -> ".join(f"{m:.0f}" for m in reload_rss))
    total_good = int((rec[:, 1] == 1).sum())
    print(
        f"good requests {total_good}, errors among them {sum(w['good_errors'] for w in windows)}; "
        f"bad requests {int((rec[:, 1] == 0).sum())}, not answered 4xx {sum(w['bad_not_4xx'] for w in windows)}"
    )
    return windows, growth


if __name__ == "__main__":
    raise SystemExit(main())
