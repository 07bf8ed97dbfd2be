"""The Open Inference Protocol over gRPC (``inference.GRPCInferenceService``) and ``grpc.health.v1``,
served by ``grpc.aio`` on its own port in the same process and event loop as the HTTP server, through
the same ``DataPlane``: the batcher, the monitor, the limits and the model metadata are the HTTP
routes'. On when ``SNCM_GRPC_PORT`` is set (``Settings.grpc_port``).

- ServerLive, ServerReady, ModelReady, ServerMetadata, ModelMetadata, ModelInfer (and Triton's
  bidirectional ModelStreamInfer, one answer per request in order) answer as their HTTP counterparts (``/v2/health/live``, ``/v2/health/ready``, ``/v2/models/sncm/ready``, ``/v2``,
  ``/v2/models/sncm``, ``.../infer``); any other method of Triton's service is UNIMPLEMENTED (grpc's
  answer for a method no handler registers).
- ModelInfer takes each input's bytes in ``raw_input_contents`` (in the order of ``inputs``) or
  typed ``contents`` (UINT8 in ``uint_contents``, INT32 in ``int_contents``, INT64 in
  ``int64_contents``, FP32 / FP64 in ``fp32_contents`` / ``fp64_contents``), and answers every
  requested output (all when none is named) in ``raw_output_contents``, as Triton does. The tensors
  are validated by the HTTP route's code (``oip.parse_infer_header``).
- Errors: a malformed message or tensor is INVALID_ARGUMENT naming the field (requests are decoded
  in the handler, so a bad protobuf never becomes grpc's own INTERNAL); an unknown model or version
  NOT_FOUND; a full queue or too many calls in flight RESOURCE_EXHAUSTED; no bundle loaded
  UNAVAILABLE; a batch over its time DEADLINE_EXCEEDED. A message over ``max_body_bytes`` and a
  call beyond ``grpc_max_concurrent_calls`` in flight (the health and readiness RPCs excepted, as
  the HTTP probes are) are RESOURCE_EXHAUSTED, refused by this module's
  handler before the message is decoded, so ``sncm_grpc_requests_total`` counts them (grpc's own
  limits sit above as a backstop: 1 MiB over the body limit, twice the call bound).
"""

from __future__ import annotations

import logging
import sys
import time

import grpc
from google.protobuf.message import DecodeError

from sncm import __version__
from sncm.errors import InvalidInputError, SNCMError
from sncm.grpc_v2 import HEALTH_SERVICE, INFERENCE_SERVICE, messages, method
from sncm.service import oip
from sncm.service.dataplane import DataPlane
from sncm.service.errors import (
    NotReadyError,
    PayloadTooLargeError,
    QueueFullError,
    TooManyRequestsError,
)
from sncm.service.settings import Settings

log = logging.getLogger("sncm.service")

# typed contents field of each datatype this model's inputs take
CONTENTS_FIELD = {
    "UINT8": "uint_contents",
    "INT32": "int_contents",
    "INT64": "int64_contents",
    "FP32": "fp32_contents",
    "FP64": "fp64_contents",
}
_STATUS = {  # SNCMError.status_code -> gRPC status
    400: grpc.StatusCode.INVALID_ARGUMENT,
    404: grpc.StatusCode.NOT_FOUND,
    413: grpc.StatusCode.RESOURCE_EXHAUSTED,
    415: grpc.StatusCode.INVALID_ARGUMENT,
    422: grpc.StatusCode.INVALID_ARGUMENT,
    429: grpc.StatusCode.RESOURCE_EXHAUSTED,
    504: grpc.StatusCode.DEADLINE_EXCEEDED,
}
MAX_NAME = 256  # characters of a model name or version in a request
# [bytes] raw-contents requests up to this size are validated on the event loop (a few frames: copies
# of ~50 KB each, cheaper than the decode pool's hand-off); typed contents and bigger ones go there
INLINE_PARSE_BYTES = 256 * 1024


def grpc_status(exc: SNCMError) -> grpc.StatusCode:
    if isinstance(exc, (QueueFullError, TooManyRequestsError, PayloadTooLargeError)):
        return grpc.StatusCode.RESOURCE_EXHAUSTED
    if isinstance(exc, NotReadyError):
        return grpc.StatusCode.UNAVAILABLE
    if exc.status_code in _STATUS:
        return _STATUS[exc.status_code]
    return grpc.StatusCode.UNAVAILABLE if exc.status_code == 503 else grpc.StatusCode.INTERNAL


def _message_text(exc: SNCMError) -> str:
    return f"{exc.where}: {exc.message}" if getattr(exc, "where", None) else str(exc)


def _decode(request_cls: type, raw: bytes):
    """A request message from its bytes; INVALID_ARGUMENT (not grpc's INTERNAL) when it is not one."""
    try:
        return request_cls.FromString(raw)
    except (DecodeError, ValueError, RuntimeError) as exc:  # protobuf's decoders raise these
        raise InvalidInputError(
            f"not a {request_cls.__name__} message ({str(exc)[:80]})", where="request"
        ) from None


def infer_header(request) -> tuple[dict, bytes]:
    """A ModelInferRequest as the JSON-shaped header and binary part the HTTP route parses."""
    raw = list(request.raw_input_contents)
    if raw and len(raw) != len(request.inputs):
        raise InvalidInputError(
            f"{len(raw)} entries for {len(request.inputs)} inputs: one per input, or none (typed contents)",
            where="raw_input_contents",
        )
    specs = []
    for i, t in enumerate(request.inputs):
        spec: dict = {"name": t.name, "datatype": t.datatype, "shape": list(t.shape)}
        if raw:
            if t.HasField("contents"):
                raise InvalidInputError(
                    "typed contents beside raw_input_contents: use one or the other",
                    where=f"inputs.{i}.contents",
                )
            spec["parameters"] = {"binary_data_size": len(raw[i])}
        else:
            field = CONTENTS_FIELD.get(t.datatype)
            values = list(getattr(t.contents, field)) if field else []
            if field is None or not values:
                where = f"inputs.{i}.contents" + (f".{field}" if field else "")
                raise InvalidInputError(
                    f"no values for input {t.name[:40]!r} ({t.datatype[:16]}): send them in "
                    f"contents.{field or '<typed field>'} or raw_input_contents",
                    where=where,
                )
            spec["data"] = values
        specs.append(spec)
    header: dict = {"inputs": specs}
    if request.parameters:
        header["parameters"] = {
            key: getattr(p, p.WhichOneof("parameter_choice") or "string_param")
            for key, p in request.parameters.items()
        }
    if request.id:
        header["id"] = request.id
    if request.outputs:
        header["outputs"] = [{"name": o.name} for o in request.outputs]
    return header, b"".join(raw)


class InferenceServicer:
    """The RPCs, each ``async (request bytes, context) -> response message``."""

    def __init__(self, plane: DataPlane) -> None:
        self.plane = plane

    @staticmethod
    def _names(name: str, version: str) -> tuple[str, str | None]:
        if len(name) > MAX_NAME or len(version) > MAX_NAME:
            raise InvalidInputError(f"model name and version are at most {MAX_NAME} characters", where="name")
        return name, version or None

    def _check_names(self, name: str, version: str) -> str:
        return self.plane.served_version(*self._names(name, version))

    async def ServerLive(self, request, context):
        return messages["ServerLiveResponse"](live=True)

    async def ServerReady(self, request, context):
        return messages["ServerReadyResponse"](ready=self.plane.ready)

    async def ModelReady(self, request, context):
        if not self.plane.ready:
            return messages["ModelReadyResponse"](ready=False)
        self._check_names(request.name, request.version)
        return messages["ModelReadyResponse"](ready=True)

    async def ServerMetadata(self, request, context):
        meta = oip.server_metadata()
        return messages["ServerMetadataResponse"](
            name=meta["name"], version=meta["version"], extensions=meta["extensions"]
        )

    async def ModelMetadata(self, request, context):
        meta = self.plane.model_metadata(*self._names(request.name, request.version))
        tensor = messages["ModelMetadataResponse"].TensorMetadata
        return messages["ModelMetadataResponse"](
            name=meta["name"],
            versions=meta["versions"],
            platform=meta["platform"],
            inputs=[tensor(**t) for t in meta["inputs"]],
            outputs=[tensor(**t) for t in meta["outputs"]],
            properties={k: str(v) for k, v in meta.get("parameters", {}).items()},
        )

    async def ModelInfer(self, request, context):
        self._check_names(request.model_name, request.model_version)
        inline = bool(request.raw_input_contents) and request.ByteSize() <= INLINE_PARSE_BYTES
        req = await self.plane.parse_oip_split(lambda: infer_header(request), inline)
        req.check_outputs(self.plane.deployment.policy.speed_output)
        result = await self.plane.infer(req.frames)
        out_cls = messages["ModelInferResponse"].InferOutputTensor
        outputs, raw = [], []
        for name, arr, _ in oip.output_tensors(
            req, result.actions, result.consistency, result.predicted_speed
        ):
            outputs.append(out_cls(name=name, datatype="FP32", shape=list(arr.shape)))
            raw.append(arr.tobytes())
        return messages["ModelInferResponse"](
            model_name=oip.MODEL_NAME,
            model_version=result.model_version,
            id=req.request_id or "",
            outputs=outputs,
            raw_output_contents=raw,
        )


class HealthServicer:
    """grpc.health.v1 Check: "" answers as /v2/health/live, the inference service as /v2/health/ready."""

    def __init__(self, plane: DataPlane) -> None:
        self.plane = plane

    async def Check(self, request, context):
        resp = messages["HealthCheckResponse"]
        status = resp.ServingStatus
        if request.service == "":
            return resp(status=status.Value("SERVING"))
        if request.service == INFERENCE_SERVICE:
            return resp(status=status.Value("SERVING" if self.plane.ready else "NOT_SERVING"))
        return resp(status=status.Value("SERVICE_UNKNOWN"))


class CallGate:
    """Calls in flight (one event loop: no lock) against the bound, and the message size limit."""

    def __init__(self, max_calls: int, max_bytes: int) -> None:
        self.max_calls, self.max_bytes, self.in_flight = max_calls, max_bytes, 0

    def admit(self, raw: bytes) -> None:
        self.check_size(raw)
        self.check_calls()

    def check_size(self, raw: bytes) -> None:
        if len(raw) > self.max_bytes:
            raise PayloadTooLargeError(
                f"message of {len(raw)} bytes; at most {self.max_bytes} (SNCM_MAX_BODY_BYTES)"
            )

    def check_calls(self) -> None:
        if self.in_flight >= self.max_calls:
            raise TooManyRequestsError(
                f"{self.in_flight} calls in flight; at most {self.max_calls} (SNCM_GRPC_MAX_CONCURRENT_CALLS)"
            )


def _handler(plane: DataPlane, service: str, name: str, fn, gate: CallGate):
    """One RPC: bytes in (decoded here), admitted by ``gate``, timed and counted by method and code,
    errors as statuses."""
    request_cls, response_cls = method(service, name)  # resolved once, not per call

    async def call(raw: bytes, context: grpc.aio.ServicerContext):
        t0, code, admitted = time.perf_counter(), grpc.StatusCode.OK, False
        try:
            gate.admit(raw)
            gate.in_flight += 1
            admitted = True
            return await fn(_decode(request_cls, raw), context)
        except SNCMError as exc:
            code = grpc_status(exc)
            await context.abort(code, _message_text(exc))
        except grpc.aio.AbortError:
            raise
        except Exception:  # a bug: logged, and the caller gets a plain INTERNAL
            code = grpc.StatusCode.INTERNAL
            log.exception("gRPC %s failed", name)
            await context.abort(code, "internal error (logged)")
        finally:
            gate.in_flight -= admitted
            elapsed = time.perf_counter() - t0
            plane.metrics.observe_grpc(name, code.name, elapsed)
            if name == "ModelInfer":
                plane.record_latency(elapsed)  # the dashboard's traffic, as for the HTTP act routes

    return grpc.unary_unary_rpc_method_handler(
        call, request_deserializer=None, response_serializer=response_cls.SerializeToString
    )


PROBES = ("ServerLive", "ServerReady", "ModelReady")  # and grpc.health.v1 Check: outside the call bound


def _stream_handler(plane: DataPlane, infer: InferenceServicer, gate: CallGate):
    """Triton's ModelStreamInfer: requests answered one by one, in order, on one stream (one call in
    flight for the bound); a refused request is an answer with ``error_message`` (Triton's form) and
    the stream goes on. Each message is counted and timed as method ``ModelStreamInfer``."""
    request_cls, response_cls = method(INFERENCE_SERVICE, "ModelStreamInfer")

    async def call(requests, context: grpc.aio.ServicerContext):
        try:
            gate.check_calls()
        except SNCMError as exc:
            plane.metrics.observe_grpc("ModelStreamInfer", grpc_status(exc).name, 0.0)
            await context.abort(grpc_status(exc), _message_text(exc))
        gate.in_flight += 1
        try:
            async for raw in requests:
                t0, code = time.perf_counter(), grpc.StatusCode.OK
                try:
                    gate.check_size(raw)
                    answer = response_cls(
                        infer_response=await infer.ModelInfer(_decode(request_cls, raw), context)
                    )
                except SNCMError as exc:
                    code = grpc_status(exc)
                    answer = response_cls(error_message=_message_text(exc))
                except Exception:  # a bug: logged; the stream goes on
                    code = grpc.StatusCode.INTERNAL
                    log.exception("gRPC ModelStreamInfer failed")
                    answer = response_cls(error_message="internal error (logged)")
                elapsed = time.perf_counter() - t0
                plane.metrics.observe_grpc("ModelStreamInfer", code.name, elapsed)
                plane.record_latency(elapsed)
                yield answer
        finally:
            gate.in_flight -= 1

    return grpc.stream_stream_rpc_method_handler(
        call, request_deserializer=None, response_serializer=response_cls.SerializeToString
    )


INFERENCE_METHODS = (
    "ServerLive",
    "ServerReady",
    "ModelReady",
    "ServerMetadata",
    "ModelMetadata",
    "ModelInfer",
)


class GrpcFrontEnd:
    """The grpc.aio server: started and stopped by the HTTP app's lifespan."""

    def __init__(self, plane: DataPlane, settings: Settings) -> None:
        self.plane, self.settings = plane, settings
        self.server: grpc.aio.Server | None = None
        self.port: int | None = None

    async def start(self) -> int:
        st = self.settings
        limit = st.max_body_bytes
        backstop = limit + (1 << 20)  # grpc refuses beyond this unread and uncounted; CallGate below it
        server = grpc.aio.server(
            options=[
                ("grpc.max_receive_message_length", backstop),
                ("grpc.max_send_message_length", backstop),
                ("grpc.so_reuseport", 0),
            ],
            maximum_concurrent_rpcs=2 * st.grpc_max_concurrent_calls,
        )
        gate = CallGate(st.grpc_max_concurrent_calls, limit)
        probes = CallGate(sys.maxsize, limit)  # liveness and readiness are never turned away (as on HTTP)
        infer, health = InferenceServicer(self.plane), HealthServicer(self.plane)
        server.add_generic_rpc_handlers(
            (
                grpc.method_handlers_generic_handler(
                    INFERENCE_SERVICE,
                    {
                        m: _handler(
                            self.plane,
                            INFERENCE_SERVICE,
                            m,
                            getattr(infer, m),
                            probes if m in PROBES else gate,
                        )
                        for m in INFERENCE_METHODS
                    }
                    | {"ModelStreamInfer": _stream_handler(self.plane, infer, gate)},
                ),
                grpc.method_handlers_generic_handler(
                    HEALTH_SERVICE,
                    {"Check": _handler(self.plane, HEALTH_SERVICE, "Check", health.Check, probes)},
                ),
            )
        )
        self.port = server.add_insecure_port(f"{st.host}:{st.grpc_port}")
        if not self.port:
            raise OSError(f"cannot listen for gRPC on {st.host}:{st.grpc_port}")
        await server.start()
        self.server = server
        log.info(
            "gRPC (Open Inference Protocol, grpc.health.v1) on %s:%d; sncm %s",
            st.host,
            self.port,
            __version__,
        )
        return self.port

    async def stop(self, grace_s: float) -> None:
        if self.server is not None:
            await self.server.stop(grace_s)
            self.server = None
