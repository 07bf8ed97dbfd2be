"""The gRPC endpoint's hardening against a real server: a message over the body limit and calls beyond
the in-flight bound are RESOURCE_EXHAUSTED (and the server goes on answering), and the process stops
cleanly with its HTTP server on SIGTERM."""

from __future__ import annotations

import concurrent.futures as cf
import signal

import numpy as np
import pytest

from sncm.clients import ActClient, ConnectError, ServerError
from sncm.clients.grpc_client import GrpcActClient
from sncm.clients.serve import ServeProcess

from .conftest import road_frames, serve, settings_for

pytest.importorskip("grpc", reason="the grpc extra (in dev: make test has it)")


def test_oversized_message_and_too_many_calls_are_resource_exhausted(tiny_bundle):
    # 64 KiB body limit: one frame (52 800 bytes) fits, two do not; one call at a time, each held
    # ~300 ms by the batcher's wait for more frames
    cfg = settings_for(
        tiny_bundle, grpc_port=0, max_body_bytes=64 * 1024, grpc_max_concurrent_calls=1, max_wait_ms=300
    )
    frames = road_frames(np.zeros(4), seed=3)
    with serve(cfg) as s, GrpcActClient(f"127.0.0.1:{s.app.state.grpc_port}") as c:
        assert np.isfinite(c.act(frames[0], 2.0, "follow_lane").steer)
        with pytest.raises(ServerError) as big:
            c.infer(frames[:2], [2.0, 2.0], ["left", "right"])
        assert big.value.status_code == 503 and "RESOURCE_EXHAUSTED" in str(big.value)
        with cf.ThreadPoolExecutor(4) as pool:
            calls = [pool.submit(c.act, frames[i], 2.0, "follow_lane") for i in range(4)]
            outcomes = []
            for f in calls:
                try:
                    outcomes.append(np.isfinite(f.result().steer))
                except ServerError as exc:
                    assert "RESOURCE_EXHAUSTED" in str(exc)
                    outcomes.append("refused")
        assert outcomes.count("refused") >= 1 and True in outcomes  # one served, the rest refused
        assert np.isfinite(c.act(frames[1], 2.0, "left").steer)  # and it goes on answering
        with ActClient(s.url) as http:
            text = http.metrics()
        assert 'sncm_grpc_requests_total{code="RESOURCE_EXHAUSTED",method="ModelInfer"}' in text


def test_sigterm_stops_grpc_with_http_cleanly(tiny_bundle, tmp_path):
    log = tmp_path / "serve.log"
    server = ServeProcess(tiny_bundle, log_path=log, grpc=True, extra_args=("--log-level", "info")).start()
    frame = road_frames(np.zeros(1), seed=4)[0]
    try:
        with GrpcActClient(server.grpc_target) as c:
            assert np.isfinite(c.act(frame, 3.0, "straight").steer)
        proc = server._proc
    finally:
        server.stop()  # SIGTERM, as Kubernetes and docker stop do
    text = log.read_text()
    # uvicorn shuts down gracefully (the lifespan's end stops gRPC first), then re-raises the signal it
    # caught, so the exit status is SIGTERM's
    assert proc.returncode in (0, -signal.SIGTERM), text[-2000:]
    assert "Application shutdown complete" in text and "Traceback" not in text, text[-2000:]
    with GrpcActClient(server.grpc_target, connect_timeout=0.3, retries=0) as c:
        with pytest.raises(ConnectError):
            c.live()
