"""The FastAPI app factory, the one error table, and the ASGI middleware (body limit, timing).

``create_app(settings, policy, registry)`` wires a ``DataPlane`` (the handler) to the routes in
``sncm.service.routes``. Every ``SNCMError`` becomes ``{"error": ...}`` with the status it carries;
FastAPI's own validation errors become 422s naming the field; an unknown route is a JSON 404. A
500 is only ever a bug of ours, and it is logged with its traceback.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from prometheus_client import CollectorRegistry
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.middleware import Middleware
from swagger_ui_bundle import swagger_ui_path

from sncm import __version__
from sncm.errors import SNCMError
from sncm.runtime import BundleRunner
from sncm.service.dataplane import DataPlane
from sncm.service.errors import PayloadTooLargeError, ValidationFailedError
from sncm.service.fastpath import ROUTE_KEY, ActFastPath
from sncm.service.routes import ACT_ROUTES, STATIC_DIR, build_router
from sncm.service.settings import Settings

log = logging.getLogger("sncm.service")
DRAIN_FACTOR = 4  # read and drop up to this many times the body limit so the client sees its 413
ACT_BODY_LIMIT = 256 * 1024  # [bytes] /act holds one frame: base64 of the largest accepted PNG fits
# Served whatever the load (probes and scrapes must see an overloaded server as it is).
UNLIMITED_PATHS = frozenset({"/v2/health/live", "/v2/health/ready", "/metrics"})


def error_response(
    status: int, message: str, headers: dict | None = None, details: list | None = None
) -> JSONResponse:
    body: dict = {"error": message}
    if details:
        body["details"] = details
    return JSONResponse(body, status_code=status, headers=headers)


async def _sncm_error(_: Request, exc: SNCMError) -> JSONResponse:
    if exc.status_code >= 500 and exc.status_code != 503:
        log.error("internal error: %s", exc)
    details = exc.details if isinstance(exc, ValidationFailedError) else None
    return error_response(exc.status_code, str(exc), getattr(exc, "headers", None), details)


async def _validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
    details = [{"loc": ".".join(str(p) for p in e["loc"]), "msg": e["msg"]} for e in exc.errors()]
    return error_response(422, "; ".join(f"{d['loc']}: {d['msg']}" for d in details), details=details)


async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    message = f"no route {request.method} {request.url.path}" if exc.status_code == 404 else str(exc.detail)
    return error_response(exc.status_code, message, getattr(exc, "headers", None))


async def _unexpected(_: Request, exc: Exception) -> JSONResponse:
    log.exception("unhandled error", exc_info=exc)
    return error_response(500, f"internal error ({type(exc).__name__}); this is a bug in sncm-serve")


# The one table: exception type -> handler.
ERROR_TABLE = {
    SNCMError: _sncm_error,
    RequestValidationError: _validation_error,
    StarletteHTTPException: _http_error,
    Exception: _unexpected,
}


class BodyLimitMiddleware:
    """413 for bodies over ``max_bytes``, declared (Content-Length) or streamed (chunked).

    The rest of an oversized body is read and dropped (up to ``DRAIN_FACTOR`` x the limit) before
    the 413 goes out, so a client that writes its whole body before reading gets the answer
    instead of a reset connection.
    """

    def __init__(self, app, max_bytes: int) -> None:
        self.app = app
        self.default_max = max_bytes
        self.max_bytes = max_bytes

    async def _drain(self, receive, already: int, limit: int) -> None:
        seen = already
        while seen <= limit * DRAIN_FACTOR:
            msg = await receive()
            if msg["type"] != "http.request":
                return
            seen += len(msg.get("body", b""))
            if not msg.get("more_body", False):
                return

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        limit = min(ACT_BODY_LIMIT, self.default_max) if scope["path"] == "/act" else self.default_max
        name = "the /act limit" if limit < self.default_max else "the limit (SNCM_MAX_BODY_BYTES)"
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and declared.isdigit() and len(declared) < 19 and int(declared) > limit:
            if int(declared) <= limit * DRAIN_FACTOR:
                await self._drain(receive, 0, limit)
            msg = f"body of {int(declared)} bytes is over {name} of {limit} bytes"
            resp = error_response(413, msg, {"Connection": "close"})
            return await resp(scope, receive, send)
        received = 0

        async def limited():
            nonlocal received
            msg = await receive()
            if msg["type"] == "http.request":
                received += len(msg.get("body", b""))
                if received > limit:
                    if msg.get("more_body", False):
                        await self._drain(receive, received, limit)
                    raise PayloadTooLargeError(f"body is over {name} of {limit} bytes", where="body")
            return msg

        return await self.app(scope, limited, send)


def _host_name(value: bytes) -> str:
    """``example.org:8000`` -> ``example.org``; ``[::1]:8000`` -> ``[::1]``."""
    text = value.decode("latin-1").strip().lower()
    if text.startswith("["):
        return text.split("]", 1)[0] + "]"
    return text.rsplit(":", 1)[0] if text.count(":") == 1 else text


class GuardMiddleware:
    """The Host allow-list (400 for another Host: no DNS rebinding from a browser page) and the bound on
    requests in flight (503 + Retry-After past it; probes and scrapes exempt)."""

    def __init__(self, app, hosts: list[str], max_concurrent: int) -> None:
        self.app = app
        self.any_host = "*" in hosts
        self.hosts = frozenset(h.lower() for h in hosts)
        self.max_concurrent = max_concurrent
        self.in_flight = 0

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        if not self.any_host:
            host = next((v for k, v in scope["headers"] if k == b"host"), b"")
            if _host_name(host) not in self.hosts:
                msg = f"Host {host.decode('latin-1')[:80]!r} is not served here (SNCM_ALLOWED_HOSTS)"
                return await error_response(400, msg)(scope, receive, send)
        if scope["path"] in UNLIMITED_PATHS:
            return await self.app(scope, receive, send)
        if self.in_flight >= self.max_concurrent:
            msg = f"{self.in_flight} requests in flight, the limit is {self.max_concurrent} (SNCM_MAX_CONCURRENT_REQUESTS)"
            return await error_response(503, msg, {"Retry-After": "1"})(scope, receive, send)
        self.in_flight += 1
        try:
            return await self.app(scope, receive, send)
        finally:
            self.in_flight -= 1


class TimingMiddleware:
    """Latency histogram and request counter by route template and status; feeds the dashboard."""

    def __init__(self, app, plane: DataPlane) -> None:
        self.app = app
        self.plane = plane

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        t0 = time.perf_counter()
        status = {"code": 500}

        async def send_wrapper(message):
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            elapsed = time.perf_counter() - t0
            # the FastAPI route's template, or what the /act fast path (which answers before
            # routing) names in the scope
            route = getattr(scope.get("route"), "path", None) or scope.get(ROUTE_KEY) or "unmatched"
            m = self.plane.metrics
            m.latency.labels(route=route).observe(elapsed)
            m.http.labels(route=route, code=str(status["code"])).inc()
            if route in ACT_ROUTES:
                self.plane.record_latency(elapsed)


async def _initial_load(plane: DataPlane) -> None:
    try:
        await plane.reload()
    except SNCMError as exc:
        log.error("%s; the server stays not ready until POST /admin/reload succeeds", exc)


class ServiceApp(FastAPI):
    """FastAPI with this service's own ASGI layers *outside* FastAPI's stack: ``outer_middleware``
    (outermost first) wraps what FastAPI builds (its ServerErrorMiddleware, its exception-telemetry
    and body-limit layers, the routes). So ``POST /act``, answered by the fast path, passes four thin
    layers instead of seven; every other request goes through all of them as before. A layer here
    that raised something other than an ``SNCMError`` would reach uvicorn (a plain 500, logged)."""

    outer_middleware: tuple = ()

    def build_middleware_stack(self):
        app = super().build_middleware_stack()
        for cls, args, kwargs in reversed(self.outer_middleware):
            app = cls(app, *args, **kwargs)
        return app


def create_app(
    settings: Settings | None = None,
    policy: BundleRunner | None = None,
    registry: CollectorRegistry | None = None,
) -> FastAPI:
    """The service. Without ``policy`` it loads ``settings.bundle`` in the background at startup and
    answers not-ready until that is done; metrics go on ``registry`` (a fresh one when ``None``)."""
    settings = settings or Settings()
    registry = registry if registry is not None else CollectorRegistry()
    plane = DataPlane(settings, registry, policy)

    @contextlib.asynccontextmanager
    async def lifespan(app_: FastAPI):
        plane.start()
        task, front = None, None
        if settings.grpc_port is not None:  # the same plane over gRPC, in this event loop
            from sncm.service.grpc_server import GrpcFrontEnd

            front = GrpcFrontEnd(plane, settings)
            app_.state.grpc_port = await front.start()
        if not plane.ready and settings.bundle is not None:
            task = asyncio.create_task(_initial_load(plane))
        try:
            yield
        finally:
            if task is not None and not task.done():
                task.cancel()
            if front is not None:
                await front.stop(settings.graceful_shutdown_s)
            plane.stop()

    app = ServiceApp(
        title="sncm-serve",
        version=__version__,
        description="Command-conditional driving policy over HTTP: /act, OIP v2, per-command drift monitor.",
        lifespan=lifespan,
        exception_handlers=ERROR_TABLE,
        docs_url=None,  # served by the operations router from the packaged Swagger UI (offline)
        redoc_url=None,
    )
    app.state.plane = plane
    app.state.settings = settings
    app.include_router(build_router(plane, settings))
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    app.mount("/docs-static", StaticFiles(directory=swagger_ui_path), name="docs-static")
    app.outer_middleware = (  # outermost first
        Middleware(TimingMiddleware, plane=plane),  # times everything, 413s included
        Middleware(GuardMiddleware, hosts=settings.hosts(), max_concurrent=settings.max_concurrent_requests),
        Middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes),
        Middleware(ActFastPath, plane=plane, error_response=error_response),  # every POST /act
    )
    return app
