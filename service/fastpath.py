"""The hot path: ``POST /act`` (a binary frame, or the JSON form), answered as plain ASGI.

A simulator client sends one frame, waits for the action and sends the next, so what it feels is
one request's round trip. Through FastAPI that round trip paid for the router, dependency
injection of the query parameters, the ``Request`` object and three middleware layers — about as
much as the inference itself (profile in ``service/README.md``). This ASGI layer answers ``/act``
itself: it reads the body, parses the query string (binary form), calls the same ``DataPlane``
parse / ``act`` methods the FastAPI route calls and writes the same JSON. Every other request
(other routes, a media type ``/act`` does not take) goes on to FastAPI untouched, and the OpenAPI
spec still documents ``/act`` through its route.

Errors are the app's: an ``SNCMError`` (a bad frame, speed or command, a body over the limit, a full
queue) becomes the same ``{"error": ...}`` body and status as everywhere else.
"""

from __future__ import annotations

from types import SimpleNamespace
from urllib.parse import parse_qsl

from sncm.errors import InvalidInputError, SNCMError
from sncm.service.dataplane import DataPlane
from sncm.service.decode import media_type_format
from sncm.wire import JSON_TYPE

ACT_ROUTE = SimpleNamespace(path="/act")  # what TimingMiddleware reads as the route template
MAX_AGENT_ID = 128  # characters, as the FastAPI route's Query(max_length=128)
_JSON_HEADERS = [(b"content-type", b"application/json")]


def _header(scope, name: bytes) -> bytes | None:
    for k, v in scope["headers"]:
        if k == name:
            return v
    return None


class ActFastPath:
    """ASGI middleware: ``POST /act`` with JSON or a binary media type is served here, the rest by ``app``."""

    def __init__(self, app, plane: DataPlane, error_response) -> None:
        self.app = app
        self.plane = plane
        self.error_response = error_response  # (status, message, headers) -> a Starlette Response

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] != "POST" or scope["path"] != "/act":
            return await self.app(scope, receive, send)
        ctype = _header(scope, b"content-type")
        mtype = ctype.decode("latin-1").split(";", 1)[0].strip().lower() if ctype else ""
        fmt = media_type_format(mtype) if mtype != JSON_TYPE else None
        if fmt is None and mtype != JSON_TYPE:  # a media type FastAPI's route refuses with its 415
            return await self.app(scope, receive, send)
        scope["route"] = ACT_ROUTE
        try:
            body = await self._body(receive)
            if body is None:  # the client went away
                return None
            if fmt is None:  # the JSON form: parsed and decoded on the decode pool
                frames = await self.plane.offload(self.plane.parse_act_body, body)
            else:
                params = dict(parse_qsl(scope["query_string"].decode("latin-1"), keep_blank_values=True))
                agent_id = params.get("agent_id")
                if agent_id is not None and len(agent_id) > MAX_AGENT_ID:
                    raise InvalidInputError(
                        f"at most {MAX_AGENT_ID} characters, got {len(agent_id)}", where="agent_id"
                    )
                frames = await self.plane.parse_binary_async(
                    body, fmt, params.get("speed"), params.get("command"), agent_id
                )
            payload = (await self.plane.act(frames))[0].model_dump_json().encode()
        except SNCMError as exc:
            resp = self.error_response(exc.status_code, str(exc), getattr(exc, "headers", None))
            return await resp(scope, receive, send)
        await send(
            {
                "type": "http.response.start",
                "status": 200,
                "headers": [*_JSON_HEADERS, (b"content-length", str(len(payload)).encode())],
            }
        )
        await send({"type": "http.response.body", "body": payload})
        return None

    @staticmethod
    async def _body(receive) -> bytes | None:
        chunks = []
        while True:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return None
            chunks.append(msg.get("body", b""))
            if not msg.get("more_body", False):
                return chunks[0] if len(chunks) == 1 else b"".join(chunks)
