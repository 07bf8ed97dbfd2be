"""Readiness, reload under load (no request lost, failed reload keeps the old bundle), full queue -> 503."""

from __future__ import annotations

import threading
import time

import httpx
import numpy as np

from sncm.runtime import BundleRunner, RuntimeOptions

from .conftest import ADMIN_TOKEN, b64, copy_bundle, road_frames, serve, settings_for

AUTH = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
FRAMES = road_frames(np.linspace(-0.5, 0.5, 8), seed=9)
BODIES = [
    {"image": b64(f.tobytes()), "speed": 2.0, "command": ["follow_lane", "left", "right", "straight"][i % 4]}
    for i, f in enumerate(FRAMES)
]


def test_not_ready_until_a_bundle_is_loaded(tiny_bundle):
    with serve(settings_for(None), wait_ready=False) as s, httpx.Client(base_url=s.url) as c:
        assert c.get("/v2/health/live").status_code == 200
        r = c.get("/v2/health/ready")
        assert r.status_code == 400 and r.json()["ready"] is False  # the v2 protocol: 4xx = false
        r = c.post("/act", json=BODIES[0])
        assert (
            r.status_code == 503 and "no bundle is loaded" in r.json()["error"] and r.headers["Retry-After"]
        )
        assert c.get("/monitor").status_code == 503
        assert "sncm_ready 0.0" in c.get("/metrics").text
        r = c.post("/admin/reload", headers=AUTH)
        assert r.status_code == 422 and "SNCM_BUNDLE" in r.json()["error"]
        r = c.post("/admin/reload", headers=AUTH, json={"bundle": str(tiny_bundle)})
        assert r.status_code == 200 and r.json()["previous"] is None
        assert c.get("/v2/health/ready").status_code == 200
        assert c.post("/act", json=BODIES[0]).status_code == 200
        assert "sncm_ready 1.0" in c.get("/metrics").text


def test_background_load_at_startup_and_a_bad_bundle_keeps_the_server_not_ready(tiny_bundle, tmp_path):
    broken = copy_bundle(tiny_bundle, tmp_path / "broken")
    (broken / "branch_right.onnx").write_bytes(b"not onnx")
    with serve(settings_for(broken), wait_ready=False) as s, httpx.Client(base_url=s.url) as c:
        deadline = time.monotonic() + 20
        while "sha256 mismatch" not in c.get("/v2/health/ready").text and time.monotonic() < deadline:
            time.sleep(0.05)
        r = c.get("/v2/health/ready")
        assert r.status_code == 400 and "branch_right.onnx" in r.json()["error"]
        assert 'sncm_reloads_total{outcome="failed"} 1.0' in c.get("/metrics").text


def test_reload_under_load_loses_no_request(tiny_bundle, tmp_path):
    b = copy_bundle(tiny_bundle, tmp_path / "b", version="tiny-b")
    tampered = copy_bundle(tiny_bundle, tmp_path / "tampered", version="tampered")
    data = bytearray((tampered / "perception.onnx").read_bytes())
    data[-10] ^= 0xFF
    (tampered / "perception.onnx").write_bytes(bytes(data))
    results: list[tuple[int, str | None, float | None]] = []
    stop = threading.Event()

    def hammer(k):
        with httpx.Client(base_url=s.url, timeout=30) as c:
            i = k
            while not stop.is_set():
                r = c.post("/act", json=BODIES[i % len(BODIES)])
                body = r.json()
                results.append((r.status_code, body.get("model_version"), body.get("steer")))
                i += 1

    with (
        serve(settings_for(tiny_bundle, max_batch_size=8)) as s,
        httpx.Client(base_url=s.url, timeout=30) as admin,
    ):
        threads = [threading.Thread(target=hammer, args=(k,)) for k in range(6)]
        for t in threads:
            t.start()
        steps = [
            (b, 200, "tiny-b"),
            (tampered, 409, "tiny-b"),
            (tiny_bundle, 200, "tiny"),
            (b, 200, "tiny-b"),
        ]
        try:
            for path, status, serving in steps:
                time.sleep(0.3)
                r = admin.post("/admin/reload", headers=AUTH, json={"bundle": str(path)})
                assert r.status_code == status, r.text
                if status == 409:
                    assert (
                        "still serving tiny-b" in r.json()["error"] and "perception.onnx" in r.json()["error"]
                    )
                assert admin.get("/v2/models/sncm").json()["versions"] == [serving]
            time.sleep(0.3)
        finally:
            stop.set()
            for t in threads:
                t.join(30)
    assert len(results) > 50
    assert {code for code, _, _ in results} == {200}
    assert {v for _, v, _ in results} == {"tiny", "tiny-b"}  # both served, never the tampered one
    assert all(v is not None and -1 <= st <= 1 for _, v, st in results)


class GatedPolicy(BundleRunner):
    """The real policy, whose ``act`` waits for a gate: lets a test hold the worker mid-batch."""

    gate: threading.Event | None = None  # None while loading: the load's own smoke test runs freely
    entered: threading.Event | None = None

    def act_full(self, images, speeds, commands):  # what the data plane calls
        if self.gate is not None:
            self.entered.set()
            self.gate.wait(20)
        return super().act_full(images, speeds, commands)


def test_full_queue_answers_503_with_retry_after(tiny_bundle):
    policy = GatedPolicy.load(tiny_bundle, RuntimeOptions())
    policy.gate, policy.entered = threading.Event(), threading.Event()
    settings = settings_for(
        tiny_bundle, queue_size=2, max_request_frames=2, max_batch_size=1, max_wait_ms=0.0, retry_after_s=3
    )
    codes: list[int] = []
    with serve(settings, policy=policy) as s:

        def send():
            with httpx.Client(base_url=s.url, timeout=30) as c:
                codes.append(c.post("/act", json=BODIES[1]).status_code)

        first = threading.Thread(target=send)
        first.start()
        assert policy.entered.wait(10)  # the worker holds frame 1
        queued = [threading.Thread(target=send) for _ in range(2)]
        for t in queued:
            t.start()
        plane = s.plane
        deadline = time.monotonic() + 10
        while plane.batcher.pending_frames < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        with httpx.Client(base_url=s.url) as c:
            r = c.post("/act", json=BODIES[2])
            assert r.status_code == 503 and r.headers["Retry-After"] == "3"
            assert "queue full" in r.json()["error"]
            policy.gate.set()
            for t in [first, *queued]:
                t.join(20)
            assert codes == [200, 200, 200]
            assert c.post("/act", json=BODIES[3]).status_code == 200
            assert 'sncm_requests_total{command="right",outcome="rejected"} 1.0' in c.get("/metrics").text


def test_a_reload_leaves_nothing_of_the_old_bundle_referenced(tiny_bundle, tmp_path):
    import gc
    import weakref

    b = copy_bundle(tiny_bundle, tmp_path / "b", version="tiny-b")
    with serve(settings_for(tiny_bundle)) as s, httpx.Client(base_url=s.url, timeout=60) as c:
        assert c.post("/act", json=BODIES[0]).status_code == 200
        old = weakref.ref(s.plane.deployment.policy)
        r = c.post("/admin/reload", headers=AUTH, json={"bundle": str(b)})
        assert r.status_code == 200 and r.json()["previous"]["model_version"] == "tiny"
        assert c.post("/act", json=BODIES[0]).json()["model_version"] == "tiny-b"
        gc.collect()
        assert old() is None  # the old runner and its sessions are gone, not merely unused
