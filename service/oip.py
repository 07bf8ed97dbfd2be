"""Open Inference Protocol (KServe v2) for the policy: metadata, and infer requests in JSON or with
the binary tensor data extension, so Triton and KServe clients work unchanged.

Inputs ``image`` UINT8 [B, 88, 200, 3], ``speed`` FP32 [B, 1] (m/s), ``command`` INT32 [B] (CIL
codes); outputs ``action`` FP32 [B, 3], ``consistency`` FP32 [B] and, for a bundle whose model has
CIL's speed head, ``predicted_speed`` FP32 [B] (m/s); a request that names none gets all the bundle
has. The request parameter ``agent_id`` (a string) says which car the frames come from, as ``/act``'s
``agent_id`` does, so the drift monitor counts them per agent; ``timestamp`` is each frame's simulation
time [s] (a number for one frame, a list or a comma-separated string of one per frame), and the optional
``route_heading_deg`` each frame's route hint [deg] in the same forms (``sncm.wire``). With the
binary extension the body is the JSON header (its length in ``Inference-Header-Content-Length``)
followed by each binary input's little-endian bytes, in the order the header lists them.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from dataclasses import dataclass

import numpy as np

from sncm import __version__
from sncm.commands import from_cil_code
from sncm.errors import InvalidInputError, SNCMError
from sncm.frame import (
    FRAME_SHAPE,
    INPUT_IMAGE,
    INPUT_SPEED,
    OUTPUT_ACTION,
    PREDICTED_SPEED,
    validate_route_heading,
    validate_timestamp,
)
from sncm.service.errors import PayloadTooLargeError
from sncm.service.schemas import MAX_AGENT_ID, MAX_REQUEST_SPEED_MS, Frames
from sncm.wire import (
    AGENT_FIELD,
    JSON_TYPE,
    MEDIA_TYPES,
    OIP_COMMAND,
    OIP_CONSISTENCY,
    OIP_EXTENSIONS,
    OIP_HEADER_LENGTH,
    OIP_MODEL,
    ROUTE_HINT_FIELD,
    TIMESTAMP_FIELD,
)

# The names of the wire contract (sncm.wire), as this module calls them.
MODEL_NAME, INPUT_COMMAND, OUTPUT_CONSISTENCY = OIP_MODEL, OIP_COMMAND, OIP_CONSISTENCY
HEADER_LENGTH, EXTENSIONS = OIP_HEADER_LENGTH, OIP_EXTENSIONS
PLATFORM = "onnxruntime_onnx"
# OIP datatype -> numpy dtype (little-endian, as the binary extension requires)
DTYPES: dict[str, np.dtype] = {
    "UINT8": np.dtype("<u1"),
    "INT32": np.dtype("<i4"),
    "INT64": np.dtype("<i8"),
    "FP32": np.dtype("<f4"),
    "FP64": np.dtype("<f8"),
}
# What each input accepts: datatypes and shape after the batch dim (alternatives allowed).
INPUTS: dict[str, tuple[tuple[str, ...], tuple[tuple[int, ...], ...]]] = {
    INPUT_IMAGE: (("UINT8",), (FRAME_SHAPE,)),
    INPUT_SPEED: (("FP32", "FP64"), ((1,), ())),
    INPUT_COMMAND: (("INT32", "INT64"), ((), (1,))),
}
OUTPUT_SPEED = PREDICTED_SPEED  # FP32 [B] m/s, bundles with CIL's speed head only
OUTPUTS = (OUTPUT_ACTION, OUTPUT_CONSISTENCY, OUTPUT_SPEED)
AGENT_PARAMETER = AGENT_FIELD  # request parameter: the car the frames come from (the monitor's agent)
MAX_RANK = 4  # no input has more dimensions (image: [B, 88, 200, 3])
# [bytes] the JSON part of an infer request (all of it without the binary extension). Parsing JSON
# numbers holds the interpreter (a decode-pool thread cannot give the loop the GIL back mid-parse):
# ~7 ms for one frame of nested lists here, ~40 ms for four, and 64 frames stalled liveness for 2 s;
# so the JSON form carries one frame (parsed in a worker process, see DataPlane) and batches use the
# binary extension, whose JSON header is a few hundred bytes.
MAX_JSON_BYTES = 320 * 1024
MAX_DIM = 1 << 20  # no dimension of a valid request comes near this


def server_metadata() -> dict:
    return {"name": "sncm-serve", "version": __version__, "extensions": list(EXTENSIONS)}


def model_metadata(model_version: str, parameters: dict | None = None, speed_output: bool = False) -> dict:
    """``GET /v2/models/sncm``: names, datatypes and shapes (-1 = the batch dimension), and
    ``parameters`` (the protocol's optional extension object): how the model is being run.
    ``speed_output``: the bundle's model has CIL's speed head (output ``predicted_speed``)."""
    meta = {
        "name": MODEL_NAME,
        "versions": [model_version],
        "platform": PLATFORM,
        "inputs": [
            {"name": INPUT_IMAGE, "datatype": "UINT8", "shape": [-1, *FRAME_SHAPE]},
            {"name": INPUT_SPEED, "datatype": "FP32", "shape": [-1, 1]},
            {"name": INPUT_COMMAND, "datatype": "INT32", "shape": [-1]},
        ],
        "outputs": [
            {"name": OUTPUT_ACTION, "datatype": "FP32", "shape": [-1, 3]},
            {"name": OUTPUT_CONSISTENCY, "datatype": "FP32", "shape": [-1]},
        ],
    }
    if speed_output:
        meta["outputs"].append({"name": OUTPUT_SPEED, "datatype": "FP32", "shape": [-1]})
    if parameters:
        meta["parameters"] = parameters
    return meta


@dataclass
class InferRequest:
    """A parsed infer request: validated frames, the request id and which outputs go back how."""

    frames: Frames
    request_id: str | None
    outputs: list[tuple[str, bool]]  # (name, as binary)
    outputs_named: bool = True  # False: the request named none, so every output the bundle has

    def check_outputs(self, speed_output: bool) -> None:
        """Refuse a named ``predicted_speed`` when the served bundle has no speed head."""
        if self.outputs_named and not speed_output:
            for i, (name, _) in enumerate(self.outputs):
                if name == OUTPUT_SPEED:
                    raise InvalidInputError(
                        f"the served bundle's model has no speed head, so no {OUTPUT_SPEED!r} output",
                        where=f"outputs.{i}",
                    )


def _split_body(body: bytes, header_length: str | None) -> tuple[dict, bytes]:
    if header_length is None:
        json_part, binary = body, b""
    else:
        try:
            n = int(header_length)
        except ValueError:
            raise InvalidInputError(
                f"must be an integer, got {header_length!r}", where=HEADER_LENGTH
            ) from None
        if not 0 < n <= len(body):
            raise InvalidInputError(f"{n} is outside the body's {len(body)} bytes", where=HEADER_LENGTH)
        json_part, binary = body[:n], body[n:]
    if len(json_part) > MAX_JSON_BYTES:
        raise PayloadTooLargeError(
            f"the JSON part of an infer request is {len(json_part)} bytes, at most {MAX_JSON_BYTES}: send "
            f"larger tensors with the binary tensor extension ({HEADER_LENGTH})",
            where="body",
        )
    try:
        header = json.loads(json_part)
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError, an integer of too many digits
        raise InvalidInputError(
            f"the inference header is not JSON ({str(exc)[:120]})", where="body"
        ) from None
    except RecursionError:
        raise InvalidInputError("the inference header is nested too deeply", where="body") from None
    if not isinstance(header, dict):
        raise InvalidInputError("the inference header must be a JSON object", where="body")
    return header, binary


def _shape(spec: dict, where: str, max_elements: int) -> tuple[int, ...]:
    """The declared shape, checked (rank, then each dimension, then the product) before any use."""
    shape = spec.get("shape")
    if not isinstance(shape, list) or not 1 <= len(shape) <= MAX_RANK:
        raise InvalidInputError(f"shape must be a list of 1 to {MAX_RANK} dimensions", where=where)
    if not all(isinstance(d, int) and not isinstance(d, bool) and 0 <= d <= MAX_DIM for d in shape):
        raise InvalidInputError(
            f"shape dimensions must be integers in [0, {MAX_DIM}], got {str(shape)[:80]}", where=where
        )
    count = math.prod(shape)  # at most MAX_DIM ** MAX_RANK: cheap
    if count > max_elements:
        raise InvalidInputError(
            f"shape {shape} has {count} elements; a request holds at most {max_elements}", where=where
        )
    return tuple(shape)


def _tensor(spec: dict, binary: bytes, offset: int, where: str, max_frames: int) -> tuple[np.ndarray, int]:
    """One input's array (in its declared shape) and the new offset into the binary part."""
    name = spec["name"]
    datatype = spec.get("datatype")
    allowed, tails = INPUTS[name]
    if not isinstance(datatype, str) or datatype not in allowed:
        raise InvalidInputError(
            f"datatype must be {' or '.join(allowed)}, got {str(datatype)[:40]!r}", where=where
        )
    per_frame = max(math.prod(t) for t in tails)
    shape = _shape(spec, where + ".shape", max_frames * per_frame)
    dtype = DTYPES[datatype]
    count = math.prod(shape)
    params = spec.get("parameters") or {}
    size = params.get("binary_data_size") if isinstance(params, dict) else None
    if size is not None:
        if not isinstance(size, int) or size != count * dtype.itemsize:
            raise InvalidInputError(
                f"binary_data_size {size!r} does not match shape {list(shape)} of {datatype} "
                f"({count * dtype.itemsize} bytes)",
                where=where,
            )
        if offset + size > len(binary):
            raise InvalidInputError(
                f"binary data ends after {len(binary) - offset} of this input's {size} bytes", where=where
            )
        arr = np.frombuffer(binary, dtype=dtype, count=count, offset=offset).reshape(shape)
        return arr, offset + size
    if "data" not in spec:
        raise InvalidInputError(
            "needs data, or parameters.binary_data_size with the binary extension", where=where
        )
    data = spec["data"]
    if not isinstance(data, list) or len(data) > count:  # bounded before numpy walks it
        raise InvalidInputError(
            f"data must be a list of at most {count} values (shape {list(shape)})", where=where + ".data"
        )
    try:
        raw = np.asarray(data)
    except (ValueError, TypeError, OverflowError) as exc:
        raise InvalidInputError(
            f"data is not a regular nested list of numbers ({str(exc)[:120]})", where=where + ".data"
        ) from None
    kinds = "iu" if dtype.kind in "iu" else "iuf"
    if raw.dtype.kind not in kinds:
        raise InvalidInputError(
            f"data must be numbers fitting {datatype}, got {raw.dtype.kind!r} values", where=where
        )
    if raw.size != count:
        raise InvalidInputError(
            f"data has {raw.size} values, shape {list(shape)} needs {count}", where=where + ".data"
        )
    if dtype.kind in "iu":
        info = np.iinfo(dtype)
        if raw.size and (raw.min() < info.min or raw.max() > info.max):
            raise InvalidInputError(f"data values must fit {datatype} [{info.min}, {info.max}]", where=where)
    return raw.reshape(shape).astype(dtype), offset


def _agent_id(header: dict) -> str | None:
    params = header.get("parameters")
    if not isinstance(params, dict) or params.get(AGENT_PARAMETER) is None:
        return None
    agent = params[AGENT_PARAMETER]
    if not isinstance(agent, str) or len(agent) > MAX_AGENT_ID:
        raise InvalidInputError(
            f"must be a string of at most {MAX_AGENT_ID} characters", where=f"parameters.{AGENT_PARAMETER}"
        )
    return agent


def _per_frame(header: dict, n: int, name: str, what: str, validate) -> list[float] | None:
    """A per-frame request parameter: a number (one frame), or one per frame as a list or a
    comma-separated string (gRPC's string_param); None when absent."""
    params = header.get("parameters")
    if not isinstance(params, dict) or params.get(name) is None:
        return None
    raw = params[name]
    where = f"parameters.{name}"
    if isinstance(raw, str):
        raw = [x for x in raw.split(",") if x.strip()]
    values = raw if isinstance(raw, list) else [raw]
    if len(values) != n:
        raise InvalidInputError(f"{len(values)} {what} for {n} frames: send one per frame", where=where)
    return [validate(v, where=where) for v in values]


def _timestamps(header: dict, n: int) -> list[float] | None:
    """The request parameter ``timestamp`` [s], one per frame."""
    return _per_frame(header, n, TIMESTAMP_FIELD, "timestamps", validate_timestamp)


def _hints(header: dict, n: int) -> list[float] | None:
    """The request parameter ``route_heading_deg`` (the route hint [deg]), one per frame."""
    return _per_frame(header, n, ROUTE_HINT_FIELD, "route hints", validate_route_heading)


def _requested_outputs(header: dict) -> list[tuple[str, bool]]:
    params = header.get("parameters") or {}
    all_binary = bool(params.get("binary_data_output", False)) if isinstance(params, dict) else False
    outs = header.get("outputs")
    if outs is None:  # the v2 protocol: no outputs named -> every output
        return [(name, all_binary) for name in OUTPUTS]
    if not isinstance(outs, list):
        raise InvalidInputError("must be a list of {name, parameters}", where="outputs")
    result = []
    for i, o in enumerate(outs):
        name = o.get("name") if isinstance(o, dict) else None
        if not isinstance(name, str) or name not in OUTPUTS:
            raise InvalidInputError(
                f"unknown output {str(name)[:40]!r}: this model has {list(OUTPUTS)}", where=f"outputs.{i}"
            )
        p = o.get("parameters") or {}
        result.append((name, bool(p.get("binary_data", all_binary)) if isinstance(p, dict) else all_binary))
    return result


def exit_with_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """Worker-process initializer: the worker ends itself when the server that started it is gone.

    A spawned worker holds both ends of its call queue, so it never sees EOF when the server dies
    (SIGKILL, a crash): without this it would outlive the server, an orphan of init, for ever.
    """

    def watch() -> None:
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent_pid:
                os._exit(0)

    threading.Thread(target=watch, name="sncm-parent-watch", daemon=True).start()


def parse_infer_portable(body: bytes, max_frames: int) -> tuple:
    """``parse_infer`` of a JSON-form body for a worker process: ``("ok", request)`` or
    ``("error", status, message, where)`` (errors travel as plain values, not as exceptions)."""
    try:
        return ("ok", parse_infer(body, None, max_frames))
    except SNCMError as exc:
        return ("error", exc.status_code, exc.message, exc.where)


def raise_portable(status: int, message: str, where: str | None):
    """Re-raise in the server what ``parse_infer_portable`` reported."""
    cls = PayloadTooLargeError if status == 413 else InvalidInputError
    raise cls(message, where=where)


def parse_infer(body: bytes, header_length: str | None, max_frames: int) -> InferRequest:
    """An OIP infer body (JSON, or JSON + binary) to validated frames."""
    header, binary = _split_body(body, header_length)
    return parse_infer_header(header, binary, max_frames)


def parse_infer_header(header: dict, binary: bytes, max_frames: int) -> InferRequest:
    """An infer request already split into its JSON-shaped header and the binary inputs' bytes (in
    the order the header lists them): what the HTTP body and the gRPC message both come to."""
    inputs = header.get("inputs")
    if not isinstance(inputs, list):
        raise InvalidInputError(f"must be a list of tensors {sorted(INPUTS)}", where="inputs")
    arrays: dict[str, np.ndarray] = {}
    offset = 0
    for i, spec in enumerate(inputs):
        where = f"inputs.{i}"
        name = spec.get("name") if isinstance(spec, dict) else None
        if not isinstance(name, str) or name not in INPUTS:
            raise InvalidInputError(
                f"unknown input {str(name)[:40]!r}: this model takes {sorted(INPUTS)}", where=where
            )
        if name in arrays:
            raise InvalidInputError(f"input {name!r} given twice", where=where)
        arrays[name], offset = _tensor(spec, binary, offset, f"{where} ({name})", max_frames)
    if offset != len(binary):
        raise InvalidInputError(
            f"{len(binary) - offset} bytes of binary data belong to no input", where="body"
        )
    missing = sorted(set(INPUTS) - set(arrays))
    if missing:
        raise InvalidInputError(f"missing input(s) {missing}", where="inputs")
    frames = _frames(arrays, max_frames)
    agent = _agent_id(header)
    if agent is not None:
        frames.agent_ids[:] = [agent] * len(frames)
    frames.timestamps = _timestamps(header, len(frames))
    frames.hints = _hints(header, len(frames))
    rid = header.get("id")
    if rid is not None and (not isinstance(rid, str) or len(rid) > 256):
        raise InvalidInputError("id must be a string of at most 256 characters", where="id")
    return InferRequest(frames, rid, _requested_outputs(header), header.get("outputs") is not None)


def output_tensors(
    req: InferRequest, actions: np.ndarray, consistency: np.ndarray, predicted_speed: np.ndarray | None
) -> list[tuple[str, np.ndarray, bool]]:
    """(name, little-endian FP32 array, as binary) for each output the request gets, in its order;
    shared by the HTTP and gRPC transports. ``predicted_speed`` None: the bundle has no speed head."""
    tensors = {OUTPUT_ACTION: actions, OUTPUT_CONSISTENCY: consistency, OUTPUT_SPEED: predicted_speed}
    return [
        (name, np.ascontiguousarray(tensors[name], dtype="<f4"), as_binary)
        for name, as_binary in req.outputs
        if tensors[name] is not None
    ]


def _frames(arrays: dict[str, np.ndarray], max_frames: int) -> Frames:
    image, speed, command = arrays[INPUT_IMAGE], arrays[INPUT_SPEED], arrays[INPUT_COMMAND]
    b = image.shape[0] if image.ndim else 0
    for name, arr in arrays.items():
        tail = arr.shape[1:]
        if arr.ndim == 0 or arr.shape[0] != b or tail not in INPUTS[name][1]:
            shapes = " or ".join(str([b, *t]) for t in INPUTS[name][1])
            raise InvalidInputError(f"shape {list(arr.shape)}, expected {shapes}", where=f"inputs ({name})")
    if not 1 <= b <= max_frames:
        raise InvalidInputError(
            f"batch of {b}; between 1 and {max_frames} frames per request", where="inputs (image)"
        )
    raw = speed.reshape(b).astype(np.float64)
    bad = np.flatnonzero(~np.isfinite(raw) | (raw < 0) | (raw > MAX_REQUEST_SPEED_MS))
    if bad.size:
        i = int(bad[0])
        raise InvalidInputError(
            f"must be finite and >= 0 m/s (at most {MAX_REQUEST_SPEED_MS:g}), got {float(raw[i])}",
            where=f"inputs (speed)[{i}]",
        )
    speeds = raw.astype(np.float32)
    codes = command.reshape(b).astype(np.int64)
    # UnknownCommandError names the lowest unknown code (a set, not np.unique: cheaper on few frames)
    branches = {c: int(from_cil_code(c)) for c in sorted(set(codes.tolist()))}
    commands = np.array([branches[int(c)] for c in codes], dtype=np.int64)
    return Frames(np.ascontiguousarray(image), speeds, commands, [None] * b)


def infer_response(
    req: InferRequest,
    model_version: str,
    actions: np.ndarray,
    consistency: np.ndarray,
    predicted_speed: np.ndarray | None = None,
) -> tuple[bytes, dict[str, str]]:
    """The response body and its headers; binary outputs follow the JSON header when asked for."""
    outputs, blobs = [], []
    for name, arr, as_binary in output_tensors(req, actions, consistency, predicted_speed):
        out = {"name": name, "datatype": "FP32", "shape": list(arr.shape)}
        if as_binary:
            blob = arr.tobytes()
            out["parameters"] = {"binary_data_size": len(blob)}
            blobs.append(blob)
        else:
            out["data"] = arr.ravel().tolist()
        outputs.append(out)
    doc = {"model_name": MODEL_NAME, "model_version": model_version, "outputs": outputs}
    if req.request_id is not None:
        doc["id"] = req.request_id
    head = json.dumps(doc, separators=(",", ":")).encode()
    if not blobs:
        return head, {"Content-Type": JSON_TYPE}
    return head + b"".join(blobs), {"Content-Type": MEDIA_TYPES["raw"], HEADER_LENGTH: str(len(head))}
