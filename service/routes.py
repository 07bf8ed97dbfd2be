"""HTTP routes: read bodies and headers, call the ``DataPlane``, write responses. Nothing else."""

from __future__ import annotations

import hmac
from pathlib import Path

from fastapi import APIRouter, Header, Query, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from sncm.service import oip
from sncm.service.dataplane import DataPlane
from sncm.service.decode import MEDIA_TYPES
from sncm.service.errors import (
    AdminDisabledError,
    UnauthorizedError,
)
from sncm.service.parsing import refuse_media_type
from sncm.service.schemas import (
    ActBatchRequest,
    ActBatchResponse,
    ActRequest,
    ActResponse,
    ErrorResponse,
    NotReady,
    ReloadRequest,
    json_body,
    validate_body,
)
from sncm.service.settings import Settings
from sncm.wire import JSON_TYPE
from sncm.wire import MEDIA_TYPES as WIRE_MEDIA_TYPES

JSON = JSON_TYPE
OIP_BODY_TYPES = (JSON, WIRE_MEDIA_TYPES["raw"])  # either form; Inference-Header-Content-Length decides
STATIC_DIR = Path(__file__).parent / "static"
ACT_ROUTES = (
    "/act",
    "/act/batch",
    "/v2/models/{model_name}/infer",
    "/v2/models/{model_name}/versions/{version}/infer",
)
ERRORS = {code: {"model": ErrorResponse} for code in (400, 401, 403, 404, 409, 413, 415, 422, 500, 503)}
_ACT_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            JSON: {"schema": ActRequest.model_json_schema()},
            **{t: {"schema": {"type": "string", "format": "binary"}} for t in MEDIA_TYPES},
        },
    }
}


def _inlined(schema: dict) -> dict:
    """A pydantic JSON schema with its ``$defs`` inlined (so it stands alone inside an OpenAPI document)."""
    defs = schema.pop("$defs", {})

    def walk(node):
        if isinstance(node, dict):
            ref = node.get("$ref")
            if isinstance(ref, str) and ref.startswith("#/$defs/"):
                return walk(dict(defs[ref.rsplit("/", 1)[1]]))
            return {k: walk(v) for k, v in node.items()}
        if isinstance(node, list):
            return [walk(v) for v in node]
        return node

    return walk(schema)


_BATCH_BODY = {
    "requestBody": {
        "required": True,
        "content": {JSON: {"schema": _inlined(ActBatchRequest.model_json_schema())}},
    }
}
_METRICS = {
    200: {"description": "Prometheus text format", "content": {"text/plain": {"schema": {"type": "string"}}}}
}


def media_type(request: Request) -> str:
    return (request.headers.get("content-type") or "").split(";", 1)[0].strip().lower()


def require_json(request: Request) -> None:
    if media_type(request) != JSON:
        refuse_media_type(request.headers.get("content-type"), (JSON,))


def check_oip_body_type(request: Request) -> None:
    """An OIP infer body's type: JSON or the binary extension's octet-stream; or **no Content-Type at
    all from a request without an ``Origin`` header**, read as the reference servers read it (JSON, or
    binary when ``Inference-Header-Content-Length`` is present): the standard KServe v2 / Triton HTTP
    clients send none. A browser adds ``Origin`` to every cross-origin POST, and a body without a type
    is a CORS-simple request, so one with an ``Origin`` and no allowed type is refused (415): no page
    on another site can reach the model or the monitor.
    """
    mtype = media_type(request)
    if mtype in OIP_BODY_TYPES:
        return
    if not mtype and "origin" not in request.headers:
        return
    why = " (a request with an Origin header must name its Content-Type)" if not mtype else ""
    refuse_media_type(request.headers.get("content-type"), OIP_BODY_TYPES, why)


def check_bearer(settings: Settings, authorization: str | None) -> None:
    """Bearer token check for admin routes (constant-time compare); 403 when admin is disabled."""
    token = settings.admin_token_value()
    if token is None:
        raise AdminDisabledError("admin endpoints are disabled: set SNCM_ADMIN_TOKEN to enable them")
    if not authorization:
        raise UnauthorizedError("missing header 'Authorization: Bearer <token>'")
    scheme, _, given = authorization.partition(" ")
    if scheme.lower() != "bearer" or not given.strip():
        raise UnauthorizedError("the Authorization header must be 'Bearer <token>'")
    if not hmac.compare_digest(given.strip().encode(), token.encode()):
        raise UnauthorizedError("wrong bearer token", invalid_token=True)


def model_json(model) -> Response:
    return Response(model.model_dump_json(), media_type=JSON)


def build_router(plane: DataPlane, settings: Settings) -> APIRouter:
    """Every route: the act family, the Open Inference Protocol, and operations."""
    r = APIRouter()
    r.include_router(act_router(plane))
    r.include_router(oip_router(plane))
    r.include_router(operations_router(plane, settings))
    return r


def act_router(plane: DataPlane) -> APIRouter:
    """``/act`` (JSON or a binary frame) and ``/act/batch``."""
    r = APIRouter()

    @r.post(
        "/act",
        response_model=ActResponse,
        responses=ERRORS,
        openapi_extra=_ACT_BODY,
        summary="Act on one frame (JSON with base64 image, or the frame itself as the body)",
    )
    async def act(
        request: Request,
        speed: str | None = Query(None, description="binary form only: speed [m/s]"),
        command: str | None = Query(None, description="binary form only: command name or CIL code"),
        agent_id: str | None = Query(
            None, description="binary form only: echoed back (at most 128 characters)"
        ),
        timestamp: str | None = Query(
            None, description="binary form only: the frame's simulation time [s], monotone per agent_id"
        ),
        route_heading_deg: str | None = Query(
            None,
            description="binary form only: the route hint, the heading change [deg, > 0 = left] the route "
            "plans over the current command's stretch (junction commands; optional)",
        ),
    ) -> Response:
        query = {
            "speed": speed,
            "command": command,
            "agent_id": agent_id,
            "timestamp": timestamp,
            "route_heading_deg": route_heading_deg,
        }
        frames = await plane.parse_act_http(
            media_type(request), request.headers.get("content-type"), await request.body(), query
        )
        return model_json((await plane.act(frames))[0])

    @r.post(
        "/act/batch",
        response_model=ActBatchResponse,
        responses=ERRORS,
        openapi_extra=_BATCH_BODY,
        summary="Act on many frames in one call",
    )
    async def act_batch(request: Request) -> Response:
        require_json(request)
        frames = await plane.offload(plane.parse_act_batch_body, await request.body())
        actions = await plane.act(frames)
        return model_json(ActBatchResponse(actions=actions, model_version=actions[0].model_version))

    return r


def oip_router(plane: DataPlane) -> APIRouter:
    """The Open Inference Protocol (KServe v2): metadata and health, then infer (JSON or binary tensors)."""
    r = APIRouter()
    r.include_router(oip_metadata_router(plane))
    r.include_router(oip_infer_router(plane))
    return r


def oip_metadata_router(plane: DataPlane) -> APIRouter:
    """OIP server and model metadata, liveness, server and model readiness."""
    r = APIRouter()
    served_version = plane.served_version

    @r.get("/v2", summary="OIP server metadata")
    async def v2_server() -> dict:
        return oip.server_metadata()

    @r.get("/v2/health/live", summary="OIP liveness")
    async def v2_live() -> dict:
        return {"live": True}

    @r.get(
        "/v2/health/ready",
        summary="OIP readiness: 200 once a bundle is loaded and the worker is healthy, 400 otherwise",
        responses={400: {"model": NotReady}},
    )
    async def v2_ready() -> JSONResponse:
        if plane.ready:
            return JSONResponse({"ready": True})
        # The v2 protocol: 200 means true, a 4xx false (Kubernetes probes fail on any status >= 400)
        return JSONResponse({"ready": False, "error": plane.not_ready_reason()}, status_code=400)

    @r.get("/v2/models/{model_name}", responses=ERRORS, summary="OIP model metadata")
    async def v2_model(model_name: str) -> dict:
        return plane.model_metadata(model_name)

    @r.get(
        "/v2/models/{model_name}/versions/{version}",
        responses=ERRORS,
        summary="OIP model metadata, one version",
    )
    async def v2_model_version(model_name: str, version: str) -> dict:
        return plane.model_metadata(model_name, version)

    def _model_ready(model_name: str, version: str | None) -> JSONResponse:
        if model_name != oip.MODEL_NAME:
            served_version(model_name)  # the 404 naming the served model
        if not plane.ready:
            body = {"name": model_name, "ready": False, "error": plane.not_ready_reason()}
            return JSONResponse(body, status_code=400)
        served_version(model_name, version)
        return JSONResponse({"name": model_name, "ready": True})

    @r.get(
        "/v2/models/{model_name}/ready",
        responses={**ERRORS, 400: {"model": NotReady}},
        summary="OIP model readiness (200 true, 400 false)",
    )
    async def v2_model_ready(model_name: str) -> JSONResponse:
        return _model_ready(model_name, None)

    @r.get(
        "/v2/models/{model_name}/versions/{version}/ready",
        responses={**ERRORS, 400: {"model": NotReady}},
        summary="OIP model readiness, one version",
    )
    async def v2_model_version_ready(model_name: str, version: str) -> JSONResponse:
        return _model_ready(model_name, version)

    return r


def oip_infer_router(plane: DataPlane) -> APIRouter:
    """``POST /v2/models/{name}[/versions/{v}]/infer``."""
    r = APIRouter()
    served_version = plane.served_version

    async def _infer(
        request: Request, model_name: str, version: str | None, header_length: str | None
    ) -> Response:
        served_version(model_name, version)  # before reading the body: an unknown model costs nothing
        check_oip_body_type(request)
        body, headers = await plane.infer_oip(
            await request.body(),
            header_length,
            model_name,
            version,
            request.headers.get("content-encoding", "identity"),
        )
        return Response(body, headers=headers)

    @r.post(
        "/v2/models/{model_name}/infer", responses=ERRORS, summary="OIP infer (JSON or binary tensor data)"
    )
    async def v2_infer(
        request: Request,
        model_name: str,
        inference_header_content_length: str | None = Header(
            None, description="binary extension: JSON length"
        ),
    ) -> Response:
        return await _infer(request, model_name, None, inference_header_content_length)

    @r.post(
        "/v2/models/{model_name}/versions/{version}/infer", responses=ERRORS, summary="OIP infer, one version"
    )
    async def v2_infer_version(
        request: Request,
        model_name: str,
        version: str,
        inference_header_content_length: str | None = Header(None),
    ) -> Response:
        return await _infer(request, model_name, version, inference_header_content_length)

    return r


def operations_router(plane: DataPlane, settings: Settings) -> APIRouter:
    """The index, metrics, the monitor, the dashboard and admin."""
    r = APIRouter()

    @r.get("/", summary="Links to what this server offers")
    async def index() -> dict:
        return {
            "service": "sncm-serve",
            "ready": plane.ready,
            "links": [
                "/act",
                "/act/batch",
                "/v2",
                "/v2/models/sncm",
                "/monitor",
                "/dashboard",
                "/metrics",
                "/docs",
            ],
        }

    @r.get("/metrics", summary="Prometheus text format", response_class=Response, responses=_METRICS)
    async def metrics() -> Response:
        return Response(generate_latest(plane.metrics.registry), media_type=CONTENT_TYPE_LATEST)

    @r.get(
        "/monitor", responses=ERRORS, summary="Per command: window histogram, prior, D_B, threshold, drift"
    )
    async def monitor() -> dict:
        return plane.monitor_view()

    @r.post("/monitor/reset", responses=ERRORS, summary="Start a new monitor window (bearer token)")
    async def monitor_reset(authorization: str | None = Header(None)) -> dict:
        check_bearer(settings, authorization)
        return plane.reset_monitor()

    @r.get("/docs", include_in_schema=False)
    async def docs() -> Response:
        # Swagger UI from the swagger-ui-bundle package, served here: /docs works with no internet
        return get_swagger_ui_html(
            openapi_url="/openapi.json",
            title="sncm-serve API",
            swagger_js_url="/docs-static/swagger-ui-bundle.js",
            swagger_css_url="/docs-static/swagger-ui.css",
            swagger_favicon_url="/docs-static/favicon-32x32.png",
        )

    @r.get("/dashboard", include_in_schema=False)
    async def dashboard() -> FileResponse:
        return FileResponse(STATIC_DIR / "dashboard.html", media_type="text/html")

    @r.post(
        "/admin/reload",
        responses=ERRORS,
        summary="Load a bundle beside the served one and swap (bearer token)",
    )
    async def admin_reload(request: Request, authorization: str | None = Header(None)) -> dict:
        check_bearer(settings, authorization)
        body = await request.body()
        bundle = None
        if body:
            require_json(request)
            bundle = validate_body(ReloadRequest, json_body(body)).bundle
        return await plane.reload(bundle)

    return r
