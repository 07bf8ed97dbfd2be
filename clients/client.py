"""``ActClient`` and ``AsyncActClient``: talk to ``sncm-serve`` over HTTP (httpx, keep-alive).

    from sncm.clients import ActClient, ActClientError
    with ActClient("http://127.0.0.1:8000", binary=True) as client:
        r = client.act(frame, speed=4.2, command="left")      # ActResult: r.steer, r.throttle, r.brake
        out = client.infer(frames, speeds, commands)          # OIP (KServe v2) infer, binary tensors

Both clients keep one connection pool open (keep-alive) and time out per request. They retry
*connection* failures only (``httpx.ConnectError``/``ConnectTimeout``: nothing reached the server),
with exponential backoff; an HTTP answer, 4xx or 5xx, is never retried, and a read timeout is not
either (the server may be working on it). Everything raised derives from ``ActClientError``.
The request bodies and answer parsing live in ``sncm.clients.wire`` (no I/O), shared by both.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass

import httpx

from sncm.clients import wire
from sncm.clients.errors import (
    ActClientError,
    ClientInputError,
    ConnectError,
    HTTPStatusError,
    RequestRejectedError,
    RequestTimeoutError,
    ResponseDecodingError,
    ServerError,
    TransportError,
)
from sncm.clients.wire import ActResult, InferResult, Prepared

DEFAULT_URL = "http://127.0.0.1:8000"
RETRYABLE = (httpx.ConnectError, httpx.ConnectTimeout)  # the request never reached the server
NOT_READY = (400, 503)  # OIP says 400 for "not ready"; sncm-serve answers 503 with Retry-After


@dataclass(frozen=True)
class ClientConfig:
    """How a client connects and what form it sends.

    ``timeout`` [s] bounds each read/write/pool wait, ``connect_timeout`` [s] each connection
    attempt; ``retries`` is how many more connection attempts follow a failed one, waiting
    ``backoff_s * 2**k`` [s] before the k-th. ``binary`` sends ``/act`` frames as the request body
    instead of base64 in JSON; ``image_format`` is raw (lossless, no encoding cost), png or jpeg.
    """

    base_url: str = DEFAULT_URL
    timeout: float = 10.0  # [s]
    connect_timeout: float = 2.0  # [s]
    retries: int = 3
    backoff_s: float = 0.1  # [s]
    binary: bool = False
    image_format: str = "raw"
    max_connections: int = 16
    agent_id: str | None = None
    admin_token: str | None = None  # SNCM_ADMIN_TOKEN: for reset_monitor() and reload()

    def __post_init__(self) -> None:
        if not self.base_url.startswith(("http://", "https://")):
            raise ClientInputError(f"base_url must start with http:// or https://, got {self.base_url!r}")
        if not (self.timeout > 0 and self.connect_timeout > 0):
            raise ClientInputError(f"timeouts must be > 0 s, got {self.timeout}, {self.connect_timeout}")
        if self.retries < 0 or self.backoff_s < 0:
            raise ClientInputError(
                f"retries and backoff_s must be >= 0, got {self.retries}, {self.backoff_s}"
            )
        if self.max_connections < 1:
            raise ClientInputError(f"max_connections must be >= 1, got {self.max_connections}")
        wire.check_format(self.image_format)

    def httpx_options(self) -> dict:
        return {
            "base_url": self.base_url.rstrip("/"),
            "timeout": httpx.Timeout(self.timeout, connect=self.connect_timeout),
            "limits": httpx.Limits(
                max_connections=self.max_connections, max_keepalive_connections=self.max_connections
            ),
            "headers": {"User-Agent": "sncm-client"},
        }

    def delay(self, attempt: int) -> float:
        """Seconds to wait before retry number ``attempt`` (0-based)."""
        return self.backoff_s * (2**attempt)


def poll_ready(ready, name: str, timeout_s: float, poll_s: float) -> None:
    """Call ``ready()`` until it is true; the last ``TransportError``, or a 503 ``ServerError`` naming
    ``name``, after ``timeout_s`` [s] (both clients' ``wait_until_ready``)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if ready():
                return
            last: ActClientError = ServerError(f"{name} is not ready", status_code=503, error="not ready")
        except TransportError as exc:
            last = exc
        if time.monotonic() > deadline:
            raise last
        time.sleep(poll_s)


def _config(base_url: str, config: ClientConfig | None, overrides: dict) -> ClientConfig:
    if config is not None:
        if overrides:
            raise ClientInputError(f"pass either config or keyword options, not both ({sorted(overrides)})")
        return config
    return ClientConfig(base_url=base_url, **overrides)


def _transport_error(exc: httpx.TransportError, prep: Prepared, attempts: int) -> TransportError:
    what = f"{prep.method} {prep.path}"
    if isinstance(exc, RETRYABLE):
        return ConnectError(f"{what}: could not connect after {attempts} attempt(s): {exc!r}")
    if isinstance(exc, httpx.TimeoutException):
        return RequestTimeoutError(f"{what}: no answer in time ({type(exc).__name__}): {exc}")
    return TransportError(f"{what}: {type(exc).__name__}: {exc}")


def _checked(prep: Prepared, resp: httpx.Response) -> httpx.Response:
    err = wire.error_for_status(prep.method, prep.path, resp.status_code, dict(resp.headers), resp.content)
    if err is not None:
        raise err
    return resp


def _json(resp: httpx.Response, what: str) -> object:
    try:
        return resp.json()
    except ValueError as exc:
        raise ResponseDecodingError(f"{what}: the answer is not JSON ({exc})") from None


class _Requests:
    """The requests both clients send, built once (``config`` is the client's)."""

    config: ClientConfig

    def _act_request(self, frame, speed, command, agent_id, timestamp, hint=None) -> Prepared:
        cfg = self.config
        return wire.act_request(
            frame,
            speed,
            command,
            binary=cfg.binary,
            image_format=cfg.image_format,
            agent_id=agent_id or cfg.agent_id,
            timestamp=timestamp,
            route_heading_deg=hint,
        )

    def _reset_request(self, token: str | None) -> Prepared:
        return wire.admin_request("/monitor/reset", token or self.config.admin_token)

    def _reload_request(self, bundle, token: str | None) -> Prepared:
        body = {} if bundle is None else {"bundle": str(bundle)}
        return wire.admin_request("/admin/reload", token or self.config.admin_token, body)


class ActClient(_Requests):
    """Synchronous client. Use as a context manager, or call ``close()``."""

    def __init__(self, base_url: str = DEFAULT_URL, *, config: ClientConfig | None = None, **options) -> None:
        self.config = _config(base_url, config, options)
        self._http = httpx.Client(**self.config.httpx_options())
        self.attempts = 0  # HTTP requests started, retries included (for tests and stats)

    def __enter__(self) -> ActClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _send(self, prep: Prepared) -> httpx.Response:
        cfg = self.config
        for attempt in range(cfg.retries + 1):
            self.attempts += 1
            try:
                resp = self._http.request(
                    prep.method,
                    prep.path,
                    content=prep.content,
                    headers=prep.headers,
                    params=prep.params or None,
                )
                return _checked(prep, resp)
            except RETRYABLE as exc:
                if attempt == cfg.retries:
                    raise _transport_error(exc, prep, attempt + 1) from None
                time.sleep(cfg.delay(attempt))
            except httpx.TransportError as exc:
                raise _transport_error(exc, prep, attempt + 1) from None
        raise AssertionError("unreachable")

    # -- the policy ------------------------------------------------------------------------------
    def act(
        self,
        frame,
        speed: float,
        command,
        *,
        agent_id: str | None = None,
        timestamp: float | None = None,
        route_heading_deg: float | None = None,
    ) -> ActResult:
        """One frame (88, 200, 3) uint8 RGB, speed [m/s], command (name, ``Command`` or CIL code);
        ``timestamp``: the frame's simulation time [s], monotone per agent (the monitor's clock);
        ``route_heading_deg``: the route hint, the heading change [deg, > 0 = left] the route plans
        over the current command's stretch (``sncm.wire.ROUTE_HINT_FIELD``)."""
        prep = self._act_request(frame, speed, command, agent_id, timestamp, route_heading_deg)
        return wire.parse_act(self._send(prep).content)

    def act_batch(
        self,
        frames,
        speeds,
        commands,
        *,
        agent_ids: list[str | None] | None = None,
        timestamps=None,
        route_headings=None,
    ) -> list[ActResult]:
        """Many frames in one ``/act/batch`` call (JSON form)."""
        prep = wire.act_batch_request(
            frames,
            speeds,
            commands,
            image_format=self.config.image_format,
            agent_ids=agent_ids,
            timestamps=timestamps,
            route_headings=route_headings,
        )
        return wire.parse_act_batch(self._send(prep).content, len(frames))

    def infer(
        self,
        images,
        speeds,
        commands,
        *,
        binary: bool = True,
        consistency: bool = True,
        request_id: str | None = None,
    ) -> InferResult:
        """OIP infer: images (B, 88, 200, 3) uint8, speeds (B,) [m/s], commands (B,)."""
        prep = wire.infer_request(
            images, speeds, commands, binary=binary, consistency=consistency, request_id=request_id
        )
        resp = self._send(prep)
        return wire.parse_infer(resp.content, dict(resp.headers), len(images))

    # -- the rest of the API ---------------------------------------------------------------------
    def get_json(self, path: str) -> object:
        """Any JSON ``GET`` (``/monitor``, ``/v2/models/sncm``, ...), status checked."""
        return _json(self._send(Prepared("GET", path)), path)

    def monitor(self) -> dict:
        """``GET /monitor``: per command the passage verdict and the frame window (samples, D_B)."""
        return self.get_json("/monitor")  # type: ignore[return-value]

    def reset_monitor(self, token: str | None = None) -> dict:
        """``POST /monitor/reset``: every command's windows start again (admin token)."""
        return _json(self._send(self._reset_request(token)), "/monitor/reset")  # type: ignore[return-value]

    def reload(self, bundle=None, token: str | None = None) -> dict:
        """``POST /admin/reload``: load ``bundle`` (the configured one when None) beside the served one
        and swap once it is verified (admin token); a failed reload leaves the old one serving."""
        return _json(self._send(self._reload_request(bundle, token)), "/admin/reload")  # type: ignore[return-value]

    def model_metadata(self) -> dict:
        return self.get_json(f"/v2/models/{wire.OIP_MODEL}")  # type: ignore[return-value]

    def metrics(self) -> str:
        """``GET /metrics``: Prometheus text."""
        return self._send(Prepared("GET", "/metrics")).text

    def live(self) -> bool:
        return bool(self.get_json("/v2/health/live").get("live"))  # type: ignore[union-attr]

    def ready(self) -> bool:
        """True once a bundle is loaded (the readiness endpoint answers 400 or 503 before)."""
        try:
            return bool(self.get_json("/v2/health/ready").get("ready"))  # type: ignore[union-attr]
        except HTTPStatusError as exc:
            if exc.status_code in NOT_READY:
                return False
            raise

    def wait_until_ready(self, timeout_s: float = 30.0, poll_s: float = 0.1) -> None:
        """Poll readiness until it holds; ``TransportError`` or ``ServerError`` after ``timeout_s``."""
        poll_ready(self.ready, self.config.base_url, timeout_s, poll_s)


class AsyncActClient(_Requests):
    """The same API as ``ActClient``, awaitable. Use ``async with``, or ``await aclose()``."""

    def __init__(self, base_url: str = DEFAULT_URL, *, config: ClientConfig | None = None, **options) -> None:
        self.config = _config(base_url, config, options)
        self._http = httpx.AsyncClient(**self.config.httpx_options())
        self.attempts = 0

    async def __aenter__(self) -> AsyncActClient:
        return self

    async def __aexit__(self, *exc) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _send(self, prep: Prepared) -> httpx.Response:
        cfg = self.config
        for attempt in range(cfg.retries + 1):
            self.attempts += 1
            try:
                resp = await self._http.request(
                    prep.method,
                    prep.path,
                    content=prep.content,
                    headers=prep.headers,
                    params=prep.params or None,
                )
                return _checked(prep, resp)
            except RETRYABLE as exc:
                if attempt == cfg.retries:
                    raise _transport_error(exc, prep, attempt + 1) from None
                await asyncio.sleep(cfg.delay(attempt))
            except httpx.TransportError as exc:
                raise _transport_error(exc, prep, attempt + 1) from None
        raise AssertionError("unreachable")

    async def act(
        self,
        frame,
        speed: float,
        command,
        *,
        agent_id: str | None = None,
        timestamp: float | None = None,
        route_heading_deg: float | None = None,
    ) -> ActResult:
        prep = self._act_request(frame, speed, command, agent_id, timestamp, route_heading_deg)
        return wire.parse_act((await self._send(prep)).content)

    async def act_batch(
        self,
        frames,
        speeds,
        commands,
        *,
        agent_ids: list[str | None] | None = None,
        timestamps=None,
        route_headings=None,
    ) -> list[ActResult]:
        prep = wire.act_batch_request(
            frames,
            speeds,
            commands,
            image_format=self.config.image_format,
            agent_ids=agent_ids,
            timestamps=timestamps,
            route_headings=route_headings,
        )
        return wire.parse_act_batch((await self._send(prep)).content, len(frames))

    async def infer(
        self,
        images,
        speeds,
        commands,
        *,
        binary: bool = True,
        consistency: bool = True,
        request_id: str | None = None,
    ) -> InferResult:
        prep = wire.infer_request(
            images, speeds, commands, binary=binary, consistency=consistency, request_id=request_id
        )
        resp = await self._send(prep)
        return wire.parse_infer(resp.content, dict(resp.headers), len(images))

    async def get_json(self, path: str) -> object:
        return _json(await self._send(Prepared("GET", path)), path)

    async def monitor(self) -> dict:
        return await self.get_json("/monitor")  # type: ignore[return-value]

    async def reset_monitor(self, token: str | None = None) -> dict:
        return _json(await self._send(self._reset_request(token)), "/monitor/reset")  # type: ignore[return-value]

    async def reload(self, bundle=None, token: str | None = None) -> dict:
        return _json(await self._send(self._reload_request(bundle, token)), "/admin/reload")  # type: ignore[return-value]

    async def model_metadata(self) -> dict:
        return await self.get_json(f"/v2/models/{wire.OIP_MODEL}")  # type: ignore[return-value]

    async def metrics(self) -> str:
        return (await self._send(Prepared("GET", "/metrics"))).text

    async def live(self) -> bool:
        return bool((await self.get_json("/v2/health/live")).get("live"))  # type: ignore[union-attr]

    async def ready(self) -> bool:
        try:
            return bool((await self.get_json("/v2/health/ready")).get("ready"))  # type: ignore[union-attr]
        except HTTPStatusError as exc:
            if exc.status_code in NOT_READY:
                return False
            raise


__all__ = [
    "ActClient",
    "ActClientError",
    "ActResult",
    "AsyncActClient",
    "ClientConfig",
    "ClientInputError",
    "ConnectError",
    "HTTPStatusError",
    "InferResult",
    "RequestRejectedError",
    "RequestTimeoutError",
    "ResponseDecodingError",
    "ServerError",
    "TransportError",
]
