"""ActClient and AsyncActClient against the real sncm-serve: every form agrees with the bundle run
directly; retries happen on connection errors only; every error is an ActClientError."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

import sncm.clients as clients
from sncm.clients import (
    ActClient,
    ActClientError,
    AsyncActClient,
    ClientInputError,
    ConnectError,
    RequestRejectedError,
    ServerError,
)
from sncm.clients.serve import ServeProcess, free_port
from sncm.commands import Command

COMMANDS = ["follow_lane", "left", "right", "straight"]


def expected(in_process, frames, speeds, commands):
    return in_process.act(
        frames, np.asarray(speeds, dtype=np.float32), np.array([int(Command[c.upper()]) for c in commands])
    )


def test_public_surface_is_pinned():
    assert sorted(clients.__all__) == sorted(set(clients.__all__))
    for name in clients.__all__:
        assert hasattr(clients, name), name
    for exc in (
        "ClientInputError",
        "ConnectError",
        "RequestTimeoutError",
        "RequestRejectedError",
        "ServerError",
        "ResponseDecodingError",
        "TransportError",
        "HTTPStatusError",
    ):
        assert issubclass(getattr(clients, exc), ActClientError)


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("image_format", ["raw", "png"])
def test_act_every_form_matches_the_bundle(served, in_process, frames, binary, image_format):
    want = expected(in_process, frames, [0.0, 2.5, 5.0, 7.5], COMMANDS)
    with ActClient(served.url, binary=binary, image_format=image_format) as client:
        for i, cmd in enumerate(COMMANDS):
            r = client.act(frames[i], speed=2.5 * i, command=cmd, agent_id="t")
            assert r.command is Command[cmd.upper()] and r.branch == int(r.command)
            np.testing.assert_allclose(r.as_array(), want[i], atol=1e-6)
            assert 0.0 <= r.consistency <= 1.0 and r.model_version == "tiny" and r.agent_id == "t"


def test_jpeg_is_lossy_but_close(served, in_process, frames):
    smooth = np.repeat(np.repeat(frames[:, ::8, ::8], 8, axis=1), 8, axis=2)[:, :88, :200].copy()
    want = expected(in_process, smooth[:1], [3.0], ["left"])[0]
    with ActClient(served.url, image_format="jpeg") as client:
        got = client.act(smooth[0], 3.0, "left").as_array()
    assert np.abs(got - want).max() < 0.2


def test_act_batch_and_oip_infer(served, in_process, frames):
    speeds = [1.0, 2.0, 3.0, 4.0]
    want = expected(in_process, frames, speeds, COMMANDS)
    with ActClient(served.url) as client:
        batch = client.act_batch(list(frames), speeds, COMMANDS)
        np.testing.assert_allclose(np.stack([r.as_array() for r in batch]), want, atol=1e-6)
        assert [r.command.label for r in batch] == COMMANDS
        codes = [Command[c.upper()].cil_code for c in COMMANDS]
        out = client.infer(frames, speeds, codes, binary=True, request_id="req-1")
        np.testing.assert_allclose(out.actions, want, atol=1e-6)
        assert out.consistency.shape == (4,) and out.request_id == "req-1"
        # the JSON form carries one frame (the server caps JSON tensors; batches use the binary form)
        one = client.infer(frames[:1], speeds[:1], codes[:1], binary=False, request_id="req-2")
        np.testing.assert_allclose(one.actions, want[:1], atol=1e-6)
        assert one.consistency.shape == (1,) and one.request_id == "req-2"
        meta = client.model_metadata()
        assert meta["name"] == "sncm" and "tiny" in meta["versions"]
        assert set(client.monitor()["commands"]) == set(COMMANDS)
        assert "sncm_" in client.metrics()
        assert client.live() and client.ready()


def test_async_client_matches(served, in_process, frames):
    want = expected(in_process, frames, [3.0] * 4, COMMANDS)

    async def go():
        async with AsyncActClient(served.url, binary=True) as client:
            results = await asyncio.gather(*[client.act(frames[i], 3.0, c) for i, c in enumerate(COMMANDS)])
            infer = await client.infer(frames, [3.0] * 4, COMMANDS)
            return results, infer, await client.ready()

    results, infer, ready = asyncio.run(go())
    np.testing.assert_allclose(np.stack([r.as_array() for r in results]), want, atol=1e-6)
    np.testing.assert_allclose(infer.actions, want, atol=1e-6)
    assert ready


def test_4xx_raises_the_base_exception_once_and_names_the_problem(served, frames):
    with ActClient(served.url, retries=3) as client:
        with pytest.raises(ActClientError) as info:
            client.get_json("/v2/models/other")
        assert isinstance(info.value, RequestRejectedError) and info.value.status_code == 404
        assert "other" in info.value.error
        assert client.attempts == 1  # an answer is never retried
        # a frame the server refuses: 422 naming the field (sent raw, past the client's own checks)
        with pytest.raises(RequestRejectedError) as info:
            client._send(
                clients.wire.Prepared(
                    "POST",
                    "/act",
                    json.dumps({"image": "@@@", "speed": 1.0, "command": "left"}).encode(),
                    {"Content-Type": "application/json"},
                )
            )
        assert info.value.status_code == 422 and "image" in info.value.error
        assert client.attempts == 2


def test_bad_input_fails_before_sending(served, frames):
    with ActClient(served.url) as client:
        for args in (
            (frames[0][:, :100], 1.0, "left"),
            (frames[0], -1.0, "left"),
            (frames[0], 1.0, "up"),
            (frames[0].astype(np.float32), 1.0, "left"),
            (frames[0], float("nan"), 2),
        ):
            with pytest.raises(ClientInputError):
                client.act(*args)
        assert client.attempts == 0
    with pytest.raises(ClientInputError):
        ActClient("ftp://x")


def test_connection_errors_are_retried_then_raised():
    port = free_port()
    with ActClient(f"http://127.0.0.1:{port}", retries=3, backoff_s=0.05) as client:
        t0 = time.perf_counter()
        with pytest.raises(ConnectError) as info:
            client.live()
        waited = time.perf_counter() - t0
    assert client.attempts == 4 and "4 attempt" in str(info.value)
    assert waited >= 0.05 + 0.1 + 0.2 - 0.01  # exponential backoff between the attempts


class _Live(BaseHTTPRequestHandler):
    def do_GET(self):  # noqa: N802 (http.server's naming)
        body = b'{"live": true}'
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


def test_a_server_that_comes_up_during_the_retries_is_reached():
    port = free_port()
    holder = {}

    def start_later():
        time.sleep(0.3)
        holder["server"] = ThreadingHTTPServer(("127.0.0.1", port), _Live)
        holder["server"].serve_forever()

    threading.Thread(target=start_later, daemon=True).start()
    try:
        with ActClient(f"http://127.0.0.1:{port}", retries=6, backoff_s=0.1) as client:
            assert client.live()
            assert client.attempts > 1
    finally:
        for _ in range(50):
            if "server" in holder:
                break
            time.sleep(0.05)
        holder["server"].shutdown()


def test_5xx_is_not_retried(tmp_path, tiny_bundle):
    # A server with no bundle answers /act with 503 (not ready): the client must not retry it.
    import subprocess

    from sncm.clients.serve import serve_command

    port = free_port()
    proc = subprocess.Popen(
        [*serve_command(), "--port", str(port), "--log-level", "warning"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        with ActClient(f"http://127.0.0.1:{port}", retries=20, backoff_s=0.1) as client:
            assert client.live()  # connection retries cover the start-up
            assert not client.ready()
            before = client.attempts
            with pytest.raises(ServerError) as info:
                client.act(np.zeros((88, 200, 3), np.uint8), 1.0, "left")
            assert info.value.status_code == 503 and info.value.retry_after_s == 1.0
            assert client.attempts == before + 1
    finally:
        proc.terminate()
        proc.wait(10)


def test_serve_process_reports_a_bad_bundle(tmp_path):
    with pytest.raises(RuntimeError, match="exited with status 2"):
        ServeProcess(tmp_path, log_path=tmp_path / "log").start()
