"""The hot path: ``POST /act`` (a binary frame, or the JSON form), answered as plain ASGI.

A simulator client sends one frame, waits for the action and sends the next, so what it feels is
one request's round trip. Through FastAPI that round trip paid for the router, dependency
injection of the query parameters, the ``Request`` object and three middleware layers — about as
much as the inference itself (profile in ``service/README.md``). This ASGI layer answers ``/act``
itself: it reads the body and the query string, calls ``DataPlane.parse_act_http`` and ``act`` --
what the FastAPI route calls too, so what ``/act`` means is written once -- and writes the same
JSON. Every other request goes on to FastAPI untouched; the route stays for the OpenAPI spec and
for an app mounted without this layer.

Errors are the app's: an ``SNCMError`` (a bad frame, speed or command, a body over the limit, a full
queue) becomes the same ``{"error": ...}`` body and status as everywhere else.
"""

from __future__ import annotations

from urllib.parse import parse_qsl

from sncm.errors import SNCMError
from sncm.service.dataplane import DataPlane

# the scope key TimingMiddleware labels a request by when no FastAPI route matched it (this layer
# answers before routing)
ROUTE_KEY = "sncm.route"
_JSON_HEADERS = [(b"content-type", b"application/json")]


def _header(scope, name: bytes) -> bytes | None:
    for k, v in scope["headers"]:
        if k == name:
            return v
    return None


class ActFastPath:
    """ASGI middleware: every ``POST /act`` is answered here (its 415 included), the rest by ``app``."""

    def __init__(self, app, plane: DataPlane, error_response) -> None:
        self.app = app
        self.plane = plane
        self.error_response = error_response  # (status, message, headers) -> a Starlette Response

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] != "POST" or scope["path"] != "/act":
            return await self.app(scope, receive, send)
        raw = _header(scope, b"content-type")
        ctype = raw.decode("latin-1") if raw else None
        mtype = ctype.split(";", 1)[0].strip().lower() if ctype else ""
        scope[ROUTE_KEY] = "/act"
        try:
            body = await self._body(receive)
            if body is None:  # the client went away
                return None
            query = dict(parse_qsl(scope["query_string"].decode("latin-1"), keep_blank_values=True))
            frames = await self.plane.parse_act_http(mtype, ctype, body, query)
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
