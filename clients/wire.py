"""What goes over the wire to ``sncm-serve`` and back, with no I/O (the sync and async clients share it).

Each ``*_request`` function returns a ``Prepared`` request (method, path, body, headers, query);
each ``parse_*`` function turns an answer's bytes into a result or raises an ``ActClientError``.
The formats are the service's (``service/routes.py``, ``service/oip.py``):

- ``POST /act`` JSON: ``{"image": base64, "format": "raw"|"png"|"jpeg", "speed": m/s, "command": name}``;
- ``POST /act`` binary: the frame itself as the body (``application/octet-stream`` for the raw
  52800 bytes, ``image/png``, ``image/jpeg``) with ``speed``, ``command``, ``agent_id`` as query
  parameters;
- ``POST /act/batch``: ``{"frames": [<the JSON form>, ...]}``;
- ``POST /v2/models/sncm/infer``: the Open Inference Protocol, as JSON or with the binary tensor
  data extension (JSON header, its length in ``Inference-Header-Content-Length``, then the tensors).
"""

from __future__ import annotations

import base64
import io
import json
from dataclasses import dataclass, field

import numpy as np

from sncm.clients.errors import (
    ClientInputError,
    HTTPStatusError,
    RequestRejectedError,
    ResponseDecodingError,
    ServerError,
)
from sncm.commands import Command, parse_command
from sncm.errors import SNCMError
from sncm.frame import (
    FRAME_SHAPE,
    INPUT_IMAGE,
    INPUT_SPEED,
    OUTPUT_ACTION,
    validate_frame,
    validate_route_heading,
    validate_speed,
    validate_timestamp,
)
from sncm.wire import (  # noqa: F401 (re-exported as the client's wire names)
    AGENT_FIELD,
    IMAGE_FORMATS,
    JSON_TYPE,
    MEDIA_TYPES,
    OIP_COMMAND,
    OIP_CONSISTENCY,
    OIP_HEADER_LENGTH,
    OIP_MODEL,
    ROUTE_HINT_FIELD,
    TIMESTAMP_FIELD,
    ImageFormat,
)

HEADER_LENGTH = OIP_HEADER_LENGTH
JPEG_QUALITY = 95


@dataclass(frozen=True)
class Prepared:
    """A request ready to send: everything httpx needs, nothing it does."""

    method: str
    path: str
    content: bytes | None = None
    headers: dict[str, str] = field(default_factory=dict)
    params: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class ActResult:
    """One ``/act`` answer: the action, the branch that produced it, and its fit to the command."""

    steer: float  # [-1, 1], negative = left
    throttle: float  # [0, 1]
    brake: float  # [0, 1]
    command: Command
    branch: int
    consistency: float  # P(command | steer) under the bundle's priors
    command_probabilities: dict[str, float]
    model_version: str
    agent_id: str | None = None
    predicted_speed: float | None = None  # [m/s] CIL's speed head; None when the bundle has none

    def as_array(self) -> np.ndarray:
        """``[steer, throttle, brake]`` float32."""
        return np.array([self.steer, self.throttle, self.brake], dtype=np.float32)


@dataclass(frozen=True)
class InferResult:
    """An OIP infer answer: ``actions`` (B, 3) float32 and, when asked for, ``consistency`` (B,)."""

    actions: np.ndarray
    consistency: np.ndarray | None
    model_version: str
    request_id: str | None = None


# -- inputs -------------------------------------------------------------------------------------
def check_inputs(
    frame: object, speed: object, command: object, where: str = ""
) -> tuple[np.ndarray, float, Command]:
    """Validate one frame locally so a bad input fails before a round trip, as ``ClientInputError``."""
    pre = f"{where}." if where else ""
    try:
        return (
            validate_frame(np.asarray(frame), f"{pre}frame"),
            validate_speed(speed, f"{pre}speed"),
            parse_command(command),
        )
    except SNCMError as exc:
        raise ClientInputError(str(exc)) from None


def check_format(image_format: str) -> str:
    if image_format not in IMAGE_FORMATS:
        raise ClientInputError(
            f"image_format must be one of {', '.join(IMAGE_FORMATS)}, got {image_format!r}"
        )
    return image_format


def encode_frame(frame: np.ndarray, image_format: str) -> bytes:
    """A validated (88, 200, 3) uint8 frame as raw bytes, PNG or JPEG."""
    if image_format == "raw":
        return frame.tobytes()
    from PIL import Image  # only the encoded forms need Pillow

    buf = io.BytesIO()
    if image_format == "png":
        Image.fromarray(frame, "RGB").save(buf, "PNG", compress_level=1)  # fast; PNG stays lossless
    else:
        Image.fromarray(frame, "RGB").save(buf, "JPEG", quality=JPEG_QUALITY)
    return buf.getvalue()


def check_timestamp(timestamp: object, where: str = TIMESTAMP_FIELD) -> float | None:
    """A frame's simulation time [s] checked locally (None passes), as ``ClientInputError``."""
    if timestamp is None:
        return None
    try:
        return validate_timestamp(timestamp, where)
    except SNCMError as exc:
        raise ClientInputError(str(exc)) from None


def check_route_heading(hint: object, where: str = ROUTE_HINT_FIELD) -> float | None:
    """A route hint [deg] checked locally (None passes), as ``ClientInputError``."""
    if hint is None:
        return None
    try:
        return validate_route_heading(hint, where)
    except SNCMError as exc:
        raise ClientInputError(str(exc)) from None


def _json_frame(
    frame: np.ndarray,
    speed: float,
    command: Command,
    image_format: str,
    agent_id: str | None,
    timestamp: float | None = None,
    hint: float | None = None,
) -> dict:
    obj = {
        "image": base64.b64encode(encode_frame(frame, image_format)).decode("ascii"),
        "format": image_format,
        "speed": speed,
        "command": command.label,
    }
    if agent_id is not None:
        obj[AGENT_FIELD] = agent_id
    if timestamp is not None:
        obj[TIMESTAMP_FIELD] = timestamp
    if hint is not None:
        obj[ROUTE_HINT_FIELD] = hint
    return obj


# -- /act ---------------------------------------------------------------------------------------
def act_request(
    frame: object,
    speed: object,
    command: object,
    *,
    binary: bool,
    image_format: str,
    agent_id: str | None,
    timestamp: object = None,
    route_heading_deg: object = None,
) -> Prepared:
    """``POST /act`` in the JSON form, or with ``binary`` the frame as the body."""
    img, v, cmd = check_inputs(frame, speed, command)
    fmt = check_format(image_format)
    t = check_timestamp(timestamp)
    h = check_route_heading(route_heading_deg)
    if binary:
        params = {"speed": repr(v), "command": cmd.label}
        if agent_id is not None:
            params[AGENT_FIELD] = agent_id
        if t is not None:
            params[TIMESTAMP_FIELD] = repr(t)
        if h is not None:
            params[ROUTE_HINT_FIELD] = repr(h)
        return Prepared("POST", "/act", encode_frame(img, fmt), {"Content-Type": MEDIA_TYPES[fmt]}, params)
    body = json.dumps(_json_frame(img, v, cmd, fmt, agent_id, t, h)).encode()
    return Prepared("POST", "/act", body, {"Content-Type": JSON_TYPE})


def act_batch_request(
    frames: object,
    speeds: object,
    commands: object,
    *,
    image_format: str,
    agent_ids: list[str | None] | None,
    timestamps: list | None = None,
    route_headings: list | None = None,
) -> Prepared:
    """``POST /act/batch``: equal-length sequences of frames, speeds [m/s] and commands (and,
    optionally, agent ids, timestamps [s] and route hints [deg])."""
    fmt = check_format(image_format)
    frames, speeds, commands = list(frames), list(np.asarray(speeds).ravel()), list(commands)  # type: ignore[arg-type]
    ids = agent_ids if agent_ids is not None else [None] * len(frames)
    stamps = list(timestamps) if timestamps is not None else [None] * len(frames)
    hints = list(route_headings) if route_headings is not None else [None] * len(frames)
    if not frames or not len(frames) == len(speeds) == len(commands) == len(ids) == len(stamps) == len(hints):
        raise ClientInputError(
            f"act_batch needs equal, non-zero numbers of frames ({len(frames)}), speeds ({len(speeds)}), "
            f"commands ({len(commands)}), agent ids ({len(ids)}), timestamps ({len(stamps)}) and route "
            f"hints ({len(hints)})"
        )
    items = []
    for i, (f, s, c, a, t, h) in enumerate(zip(frames, speeds, commands, ids, stamps, hints, strict=True)):
        img, v, cmd = check_inputs(f, s, c, where=f"frames.{i}")
        t_, h_ = (
            check_timestamp(t, f"frames.{i}.timestamp"),
            check_route_heading(h, f"frames.{i}.{ROUTE_HINT_FIELD}"),
        )
        items.append(_json_frame(img, v, cmd, fmt, a, t_, h_))
    return Prepared("POST", "/act/batch", json.dumps({"frames": items}).encode(), {"Content-Type": JSON_TYPE})


def admin_request(path: str, token: str | None, body: dict | None = None) -> Prepared:
    """A token-protected ``POST`` (``/monitor/reset``, ``/admin/reload``) with the bearer header."""
    if not token:
        raise ClientInputError(f"{path} needs the service's admin token (ClientConfig.admin_token or token=)")
    headers = {"Authorization": f"Bearer {token}"}
    if body is None:
        return Prepared("POST", path, None, headers)
    return Prepared("POST", path, json.dumps(body).encode(), {**headers, "Content-Type": JSON_TYPE})


def _act_result(obj: object) -> ActResult:
    try:
        return ActResult(
            steer=float(obj["steer"]),
            throttle=float(obj["throttle"]),
            brake=float(obj["brake"]),
            command=parse_command(obj["command"]),
            branch=int(obj["branch"]),
            consistency=float(obj["consistency"]),
            command_probabilities={str(k): float(v) for k, v in obj["command_probabilities"].items()},
            model_version=str(obj["model_version"]),
            agent_id=obj.get("agent_id"),
            predicted_speed=None if obj.get("predicted_speed") is None else float(obj["predicted_speed"]),
        )
    except (KeyError, TypeError, ValueError, AttributeError, SNCMError) as exc:
        raise ResponseDecodingError(
            f"an /act answer lacks or mangles a field ({exc!r}): {str(obj)[:200]}"
        ) from None


def _json(body: bytes, what: str) -> object:
    try:
        return json.loads(body)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ResponseDecodingError(f"{what}: the answer is not JSON ({exc}): {body[:200]!r}") from None


def parse_act(body: bytes) -> ActResult:
    return _act_result(_json(body, "/act"))


def parse_act_batch(body: bytes, expected: int) -> list[ActResult]:
    obj = _json(body, "/act/batch")
    actions = obj.get("actions") if isinstance(obj, dict) else None
    if not isinstance(actions, list) or len(actions) != expected:
        raise ResponseDecodingError(f"/act/batch: expected {expected} actions, got {str(obj)[:200]}")
    return [_act_result(a) for a in actions]


# -- OIP infer ----------------------------------------------------------------------------------
def infer_tensors(
    images: object, speeds: object, commands: object
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An infer request's inputs, checked before anything is sent: images (B, 88, 200, 3) uint8,
    speeds (B,) float32 m/s, commands (B,) little-endian int32 CIL codes (both transports)."""
    imgs = np.asarray(images)
    if imgs.ndim != 4 or imgs.shape[1:] != FRAME_SHAPE or imgs.dtype != np.uint8 or len(imgs) == 0:
        raise ClientInputError(
            f"images must be uint8 (B, 88, 200, 3) with B >= 1, got {imgs.dtype} {imgs.shape}"
        )
    b = len(imgs)
    spd = np.asarray(speeds, dtype=np.float32).reshape(-1)
    cmds = list(commands)  # type: ignore[call-overload]
    if len(spd) != b or len(cmds) != b:
        raise ClientInputError(f"{b} images need {b} speeds and commands, got {len(spd)} and {len(cmds)}")
    for i, v in enumerate(spd.tolist()):
        check_inputs(imgs[i], v, cmds[i], where=f"inputs[{i}]")
    return imgs, spd, np.array([parse_command(c).cil_code for c in cmds], dtype="<i4")


def infer_request(
    images: object,
    speeds: object,
    commands: object,
    *,
    binary: bool,
    consistency: bool,
    request_id: str | None,
) -> Prepared:
    """``POST /v2/models/sncm/infer``: images (B, 88, 200, 3) uint8, speeds (B,) m/s, commands (B,)."""
    imgs, spd, codes = infer_tensors(images, speeds, commands)
    b = len(imgs)
    tensors = [
        (INPUT_IMAGE, "UINT8", [b, *FRAME_SHAPE], np.ascontiguousarray(imgs)),
        (INPUT_SPEED, "FP32", [b, 1], spd.astype("<f4").reshape(b, 1)),
        (OIP_COMMAND, "INT32", [b], codes),
    ]
    wanted = [OUTPUT_ACTION, OIP_CONSISTENCY] if consistency else [OUTPUT_ACTION]
    header: dict = {
        "inputs": [],
        "outputs": [{"name": n, "parameters": {"binary_data": binary}} for n in wanted],
    }
    if request_id is not None:
        header["id"] = request_id
    blobs = []
    for name, dtype, shape, arr in tensors:
        spec: dict = {"name": name, "datatype": dtype, "shape": shape}
        if binary:
            blob = arr.tobytes()
            spec["parameters"] = {"binary_data_size": len(blob)}
            blobs.append(blob)
        else:
            spec["data"] = arr.ravel().tolist()
        header["inputs"].append(spec)
    head = json.dumps(header, separators=(",", ":")).encode()
    path = f"/v2/models/{OIP_MODEL}/infer"
    if not binary:
        return Prepared("POST", path, head, {"Content-Type": JSON_TYPE})
    headers = {"Content-Type": MEDIA_TYPES["raw"], HEADER_LENGTH: str(len(head))}
    return Prepared("POST", path, head + b"".join(blobs), headers)


def _oip_output(out: dict, binary: bytes, offset: int) -> tuple[str, np.ndarray, int]:
    name, shape = out["name"], [int(d) for d in out["shape"]]
    if out.get("datatype") != "FP32":
        raise ResponseDecodingError(f"OIP output {name!r} is {out.get('datatype')}, expected FP32")
    size = (out.get("parameters") or {}).get("binary_data_size")
    if size is not None:
        arr = np.frombuffer(binary, dtype="<f4", count=int(np.prod(shape)), offset=offset).reshape(shape)
        return name, arr.astype(np.float32), offset + int(size)
    return name, np.asarray(out["data"], dtype=np.float32).reshape(shape), offset


def parse_infer(body: bytes, headers: dict[str, str], batch: int) -> InferResult:
    """An OIP infer answer, JSON or binary, to arrays."""
    n = headers.get(HEADER_LENGTH.lower()) or headers.get(HEADER_LENGTH)
    head, binary = (body, b"") if n is None else (body[: int(n)], body[int(n) :])
    doc = _json(head, "OIP infer")
    try:
        outputs, offset = {}, 0
        for out in doc["outputs"]:
            name, arr, offset = _oip_output(out, binary, offset)
            outputs[name] = arr
        actions = outputs[OUTPUT_ACTION]
        if actions.shape != (batch, 3):
            raise ResponseDecodingError(f"OIP infer: action has shape {actions.shape}, expected ({batch}, 3)")
        cons = outputs.get(OIP_CONSISTENCY)
        return InferResult(
            actions, None if cons is None else cons.reshape(batch), str(doc["model_version"]), doc.get("id")
        )
    except ResponseDecodingError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise ResponseDecodingError(f"OIP infer: malformed answer ({exc!r}): {head[:200]!r}") from None


# -- status -------------------------------------------------------------------------------------
def error_for_status(
    method: str, url: str, status: int, headers: dict[str, str], body: bytes
) -> HTTPStatusError | None:
    """The ``HTTPStatusError`` a non-2xx answer means (``None`` for 2xx), with the server's message."""
    if 200 <= status < 300:
        return None
    message, details = body[:500].decode("utf-8", "replace"), None
    try:
        obj = json.loads(body)
        if isinstance(obj, dict) and "error" in obj:
            message, details = str(obj["error"]), obj.get("details")
    except (UnicodeDecodeError, json.JSONDecodeError):
        pass
    retry_after = headers.get("retry-after")
    kind = RequestRejectedError if status < 500 else ServerError
    return kind(
        f"{method} {url} answered {status}: {message}",
        status_code=status,
        error=message,
        details=details,
        retry_after_s=float(retry_after)
        if retry_after and retry_after.replace(".", "", 1).isdigit()
        else None,
    )


__all__ = [
    "IMAGE_FORMATS",
    "ActResult",
    "InferResult",
    "Prepared",
    "act_batch_request",
    "act_request",
    "error_for_status",
    "infer_request",
    "parse_act",
    "parse_act_batch",
    "parse_infer",
]
