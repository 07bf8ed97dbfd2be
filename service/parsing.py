"""Request parsing for every transport: bodies and parameters to validated ``Frames``.

Each parser counts the frames of a request it refuses once, through ``RequestParsing._refused``
(the ``invalid`` outcome of ``sncm_frames_total``), and raises the ``InvalidInputError`` the
transport turns into its 4xx. ``DataPlane`` is a ``RequestParsing``: the methods need its
``settings``, ``metrics`` and ``offload``.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from sncm.commands import parse_command
from sncm.errors import InvalidInputError, SNCMError
from sncm.frame import FRAME_SHAPE, validate_route_heading, validate_speed, validate_timestamp
from sncm.service.decode import MEDIA_TYPES, decode_base64, decode_frame, media_type_format
from sncm.service.errors import UnsupportedMediaTypeError
from sncm.service.schemas import (
    MAX_REQUEST_SPEED_MS,
    ActBatchRequest,
    ActRequest,
    Frames,
    json_body,
    validate_body,
)
from sncm.wire import JSON_TYPE, ROUTE_HINT_FIELD, TIMESTAMP_FIELD

MAX_AGENT_ID = 128  # characters of an agent id (the binary form's query parameter)
ACT_BODY_TYPES = (JSON_TYPE, *MEDIA_TYPES)  # what POST /act takes: JSON, or a frame (raw, PNG, JPEG)


def refuse_media_type(content_type: str | None, accepted, why: str = ""):
    """The 415 for a body whose Content-Type is not one of ``accepted`` (every route says it alike)."""
    got = (content_type or "none")[:80]
    raise UnsupportedMediaTypeError(
        f"Content-Type must be one of {', '.join(accepted)}; got {got}{why}", where="Content-Type"
    )


def _command_labels(frames: list) -> list[str]:
    """Best-effort command label per raw frame, for counting rejected requests."""
    out = []
    for f in frames:
        try:
            out.append(parse_command(f.get("command")).label if isinstance(f, dict) else "unknown")
        except (SNCMError, TypeError, ValueError):
            out.append("unknown")
    return out or ["unknown"]


class RequestParsing:
    """The parsers of ``/act``, ``/act/batch`` and the binary form (OIP's are in ``DataPlane``)."""

    @contextmanager
    def _refused(self, labels) -> Iterator[None]:
        """Count the frames of a request this parser refuses (``labels``: their command labels, or
        a callable giving them) as ``invalid``, then let the error go on to the transport."""
        try:
            yield
        except InvalidInputError:
            self.metrics.count_frames(labels() if callable(labels) else labels, "invalid")
            raise

    def _frames(self, reqs: list[ActRequest], prefix: str) -> Frames:
        images = np.empty((len(reqs), *FRAME_SHAPE), dtype=np.uint8)
        for i, r in enumerate(reqs):
            where = f"{prefix}.{i}.image" if prefix else "image"
            images[i] = decode_frame(decode_base64(r.image, where), r.format, where)
        speeds = np.array([r.speed for r in reqs], dtype=np.float32)
        commands = np.array([int(parse_command(r.command)) for r in reqs], dtype=np.int64)
        times = [r.timestamp for r in reqs]
        timestamps = times if any(t is not None for t in times) else None
        given = [r.route_heading_deg for r in reqs]
        hints = given if any(h is not None for h in given) else None
        return Frames(images, speeds, commands, [r.agent_id for r in reqs], timestamps, hints)

    def _json(self, body: bytes) -> object:
        with self._refused(["unknown"]):
            return json_body(body)

    def parse_act_body(self, body: bytes) -> Frames:
        """A JSON /act body (bytes) to one validated frame (decode pool)."""
        return self.parse_act(self._json(body))

    def parse_act_batch_body(self, body: bytes) -> Frames:
        """A JSON /act/batch body (bytes) to validated frames (decode pool)."""
        return self.parse_act_batch(self._json(body))

    async def parse_binary_async(
        self,
        body: bytes,
        fmt: str,
        speed: object,
        command: object,
        agent_id: str | None,
        timestamp=None,
        hint=None,
    ) -> Frames:
        """``parse_binary``: raw frames inline (a bounded copy), PNG/JPEG on the decode pool."""
        if fmt == "raw":
            return self.parse_binary(body, fmt, speed, command, agent_id, timestamp, hint)
        return await self.offload(self.parse_binary, body, fmt, speed, command, agent_id, timestamp, hint)

    def parse_act(self, obj: object) -> Frames:
        """A JSON /act body (already parsed) to one validated frame."""
        with self._refused(lambda: _command_labels([obj])):
            return self._frames([validate_body(ActRequest, obj)], "")

    def parse_act_batch(self, obj: object) -> Frames:
        """A JSON /act/batch body to validated frames (at most ``max_request_frames``)."""
        raw = obj.get("frames") if isinstance(obj, dict) else None
        raw = raw if isinstance(raw, list) else []
        with self._refused(lambda: _command_labels(raw)):
            if len(raw) > self.settings.max_request_frames:
                raise InvalidInputError(
                    f"{len(raw)} frames in one request; at most {self.settings.max_request_frames}",
                    where="frames",
                )
            return self._frames(validate_body(ActBatchRequest, obj).frames, "frames")

    def parse_binary(
        self,
        body: bytes,
        fmt: str,
        speed: object,
        command: object,
        agent_id: str | None,
        timestamp=None,
        hint=None,
    ) -> Frames:
        """The binary /act form: the body is the frame, speed and command come beside it."""
        with self._refused(lambda: _command_labels([{"command": command}])):
            if speed is None:
                raise InvalidInputError(
                    "missing: the binary form takes speed as a query parameter", where="speed"
                )
            if command is None:
                raise InvalidInputError(
                    "missing: the binary form takes command as a query parameter", where="command"
                )
            v = validate_speed(speed, where="speed")
            if v > MAX_REQUEST_SPEED_MS:
                raise InvalidInputError(
                    f"must be at most {MAX_REQUEST_SPEED_MS:g} m/s, got {v}", where="speed"
                )
            cmd = parse_command(command)
            t = None if timestamp is None else validate_timestamp(timestamp, where=TIMESTAMP_FIELD)
            h = None if hint is None else validate_route_heading(hint, where=ROUTE_HINT_FIELD)
            image = decode_frame(body, fmt, where="body")  # type: ignore[arg-type]
        stamps = None if t is None else [t]
        return Frames(
            image[None],
            np.array([v], dtype=np.float32),
            np.array([int(cmd)]),
            [agent_id],
            stamps,
            None if h is None else [h],
        )

    async def parse_act_http(self, mtype: str, content_type: str | None, body: bytes, query) -> Frames:
        """``POST /act`` whatever carries it: JSON, or a binary frame with speed, command,
        agent_id, timestamp and route_heading_deg in ``query`` (a mapping); any other media type is a 415."""
        if mtype == JSON_TYPE:
            return await self.offload(self.parse_act_body, body)
        fmt = media_type_format(mtype)
        if fmt is None:
            refuse_media_type(content_type, ACT_BODY_TYPES)
        agent_id = query.get("agent_id")
        if agent_id is not None and len(agent_id) > MAX_AGENT_ID:
            self.metrics.count_frames(_command_labels([{"command": query.get("command")}]), "invalid")
            raise InvalidInputError(
                f"at most {MAX_AGENT_ID} characters, got {len(agent_id)}", where="agent_id"
            )
        return await self.parse_binary_async(
            body,
            fmt,
            query.get("speed"),
            query.get("command"),
            agent_id,
            query.get(TIMESTAMP_FIELD),
            query.get(ROUTE_HINT_FIELD),
        )
