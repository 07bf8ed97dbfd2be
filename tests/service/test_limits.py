"""Server limits, each tried with a raw socket client against a real server on loopback.

Which limit lives where: header size, header and body timeouts are sncm's protocol layer on
uvicorn (``service/protocol.py``); idle keep-alive and graceful shutdown are uvicorn's own settings;
the Host allow-list, requests in flight, the /act body limit, the batch timeout and the worker's
health are the app's.
"""

from __future__ import annotations

import socket
import threading
import time

import httpx
import numpy as np

from sncm.runtime import RuntimeOptions
from sncm.service.app import ACT_BODY_LIMIT

from .conftest import serve, settings_for
from .test_lifecycle import GatedPolicy

FRAME = np.zeros((88, 200, 3), np.uint8).tobytes()


def _post_frame(c: httpx.Client) -> httpx.Response:
    """One blank binary frame to /act, told ``left``."""
    return c.post(
        "/act",
        content=FRAME,
        params={"speed": 1, "command": "left"},
        headers={"Content-Type": "application/octet-stream"},
    )


def _addr(url: str) -> tuple[str, int]:
    host, port = url.removeprefix("http://").split(":")
    return host, int(port)


def _act_request(host: bytes = b"127.0.0.1", extra: bytes = b"") -> bytes:
    return (
        b"POST /act?speed=3&command=left HTTP/1.1\r\nHost: " + host + b"\r\n"
        b"Content-Type: application/octet-stream\r\n" + extra + b"Content-Length: 52800\r\n\r\n" + FRAME
    )


def _read_reply(s: socket.socket) -> bytes:
    s.settimeout(10)
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = s.recv(65536)
        if not chunk:
            break
        data += chunk
    return data


def _closed_within(s: socket.socket, seconds: float) -> float | None:
    """Seconds until the server closes the connection (None if it stays open that long)."""
    s.settimeout(seconds)
    t0 = time.monotonic()
    try:
        while s.recv(65536):
            pass
    except TimeoutError:
        return None
    return time.monotonic() - t0


def test_header_size_limit_answers_431_and_closes(tiny_bundle):
    with serve(settings_for(tiny_bundle, max_header_bytes=2048)) as srv:
        with socket.create_connection(_addr(srv.url)) as s:
            s.sendall(_act_request(extra=b"X-Pad: " + b"a" * 4096 + b"\r\n"))
            reply = _read_reply(s)
            assert reply.startswith(b"HTTP/1.1 431") and b"2048 bytes" in reply
        with socket.create_connection(_addr(srv.url)) as s:  # and the server goes on serving
            s.sendall(_act_request())
            assert _read_reply(s).startswith(b"HTTP/1.1 200")


def test_a_client_trickling_its_headers_is_dropped(tiny_bundle):
    with serve(settings_for(tiny_bundle, header_timeout_s=1.0, keep_alive_s=30)) as srv:
        with socket.create_connection(_addr(srv.url)) as s:
            req = _act_request()
            t0 = time.monotonic()
            closed = False
            for i in range(40):  # one byte every 0.1 s: never a whole header block in time
                try:
                    s.sendall(req[i : i + 1])
                except OSError:
                    closed = True
                    break
                time.sleep(0.1)
                s.settimeout(0.001)
                try:
                    if s.recv(1) == b"":
                        closed = True
                        break
                except (TimeoutError, BlockingIOError):
                    pass
            assert closed and time.monotonic() - t0 < 3.0
        with socket.create_connection(_addr(srv.url)) as s:  # a silent fresh connection too
            assert (_closed_within(s, 5.0) or 99) < 2.5


def test_a_declared_body_that_never_comes_gets_408(tiny_bundle):
    with serve(settings_for(tiny_bundle, body_timeout_s=1.0)) as srv:
        with socket.create_connection(_addr(srv.url)) as s:
            s.sendall(_act_request()[:-1000])  # 1000 bytes short of what it declared
            t0 = time.monotonic()
            reply = _read_reply(s)
            assert reply.startswith(b"HTTP/1.1 408") and time.monotonic() - t0 < 3.0
        assert httpx.get(srv.url + "/v2/health/live").status_code == 200


def test_idle_keep_alive_connections_are_closed(tiny_bundle):
    with serve(settings_for(tiny_bundle, keep_alive_s=1)) as srv:
        with socket.create_connection(_addr(srv.url)) as s:
            s.sendall(_act_request())
            assert _read_reply(s).startswith(b"HTTP/1.1 200")
            after = _closed_within(s, 5.0)
            assert after is not None and after < 3.0


def test_host_allow_list(tiny_bundle):
    with serve(settings_for(tiny_bundle)) as srv:  # bound to loopback: localhost names only
        with socket.create_connection(_addr(srv.url)) as s:
            s.sendall(_act_request(host=b"attacker.example"))
            reply = _read_reply(s)
            assert reply.startswith(b"HTTP/1.1 400") and b"SNCM_ALLOWED_HOSTS" in reply
        for host in (b"127.0.0.1", b"localhost:8000"):
            with socket.create_connection(_addr(srv.url)) as s:
                s.sendall(_act_request(host=host))
                assert _read_reply(s).startswith(b"HTTP/1.1 200")
    with serve(settings_for(tiny_bundle, allowed_hosts="sim.lan, *")) as srv:
        with socket.create_connection(_addr(srv.url)) as s:
            s.sendall(_act_request(host=b"anything.example"))
            assert _read_reply(s).startswith(b"HTTP/1.1 200")


def test_requests_in_flight_are_bounded_and_probes_still_answer(tiny_bundle):
    policy = GatedPolicy.load(tiny_bundle, RuntimeOptions())
    policy.gate, policy.entered = threading.Event(), threading.Event()
    with serve(settings_for(tiny_bundle, max_concurrent_requests=2), policy=policy) as srv:
        codes: list[int] = []

        def send():
            with httpx.Client(base_url=srv.url, timeout=30) as c:
                r = _post_frame(c)
                codes.append(r.status_code)

        held = [threading.Thread(target=send) for _ in range(2)]
        for t in held:
            t.start()
        assert policy.entered.wait(10)
        time.sleep(0.3)
        with httpx.Client(base_url=srv.url, timeout=10) as c:
            r = _post_frame(c)
            assert r.status_code == 503 and r.headers["Retry-After"] == "1"
            assert "SNCM_MAX_CONCURRENT_REQUESTS" in r.json()["error"]
            t0 = time.monotonic()
            assert c.get("/v2/health/live").status_code == 200  # exempt, and fast
            assert time.monotonic() - t0 < 0.5
            assert c.get("/metrics").status_code == 200
        policy.gate.set()
        for t in held:
            t.join(20)
        assert codes == [200, 200]


def test_a_hung_batch_times_out_and_makes_the_server_not_ready(tiny_bundle):
    policy = GatedPolicy.load(tiny_bundle, RuntimeOptions())
    policy.gate, policy.entered = threading.Event(), threading.Event()
    with serve(settings_for(tiny_bundle, batch_timeout_s=0.5), policy=policy) as srv:
        with httpx.Client(base_url=srv.url, timeout=30) as c:
            t0 = time.monotonic()
            r = _post_frame(c)
            assert r.status_code == 503 and "within 0.5 s" in r.json()["error"]
            assert time.monotonic() - t0 < 3.0
            time.sleep(0.2)
            ready = c.get("/v2/health/ready")
            assert ready.status_code == 400 and "over 0.5 s" in ready.json()["error"]
            assert c.get("/v2/health/live").status_code == 200
            policy.gate.set()  # the worker comes back: ready again, and serving
            deadline = time.monotonic() + 10
            while c.get("/v2/health/ready").status_code != 200:
                assert time.monotonic() < deadline
                time.sleep(0.05)
            ok = _post_frame(c)
            assert ok.status_code == 200


def test_act_body_limit_is_one_frame_not_the_server_limit(tiny_bundle):
    with serve(settings_for(tiny_bundle)) as srv, httpx.Client(base_url=srv.url) as c:
        r = c.post("/act", content=b"\0" * (ACT_BODY_LIMIT + 1), headers={"Content-Type": "image/png"})
        assert r.status_code == 413 and "/act limit" in r.json()["error"]


def test_graceful_shutdown_finishes_requests_in_flight(tiny_bundle):
    policy = GatedPolicy.load(tiny_bundle, RuntimeOptions())
    policy.gate, policy.entered = threading.Event(), threading.Event()
    with serve(settings_for(tiny_bundle, graceful_shutdown_s=10), policy=policy) as srv:
        replies: list[bytes] = []

        def send():
            with socket.create_connection(_addr(srv.url)) as s:
                s.sendall(_act_request())
                replies.append(_read_reply(s))

        t = threading.Thread(target=send)
        t.start()
        assert policy.entered.wait(10)
        srv.server.should_exit = True  # what SIGTERM does
        time.sleep(0.5)
        with socket.socket() as probe:  # no new connections are taken meanwhile
            probe.settimeout(1)
            refused = probe.connect_ex(_addr(srv.url)) != 0
        policy.gate.set()
        t.join(15)
        assert replies and replies[0].startswith(b"HTTP/1.1 200")
        assert refused
