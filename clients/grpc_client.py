"""``GrpcActClient``: the policy over the Open Inference Protocol's gRPC transport (``sncm-serve
--grpc-port``), with the answers ``ActClient`` gives over HTTP.

    from sncm.clients.grpc_client import GrpcActClient
    with GrpcActClient("127.0.0.1:8001", agent_id="car-1") as client:
        r = client.act(frame, speed=4.2, command="left")      # ActResult, as ActClient.act
        out = client.infer(frames, speeds, commands)          # InferResult, as ActClient.infer

Each call is one ``inference.GRPCInferenceService/ModelInfer`` with the tensors in
``raw_input_contents`` (no encoding on either side) on one HTTP/2 channel. Needs the ``grpc`` extra
(``pip install 'sncm[clients,grpc]'``); imported lazily, so the HTTP client works without it.

What differs from ``/act``: the protocol's outputs are ``action``, ``consistency`` and, for a bundle
with CIL's speed head, ``predicted_speed``, so ``ActResult.command_probabilities`` is empty; the
branch is the command's (``/act`` routes the same way). ``agent_id`` travels as the request
parameter of that name, so the service's monitor counts the frames per car as for ``/act``.

Errors are the HTTP client's classes: a refused request (INVALID_ARGUMENT, NOT_FOUND, ...) is a
``RequestRejectedError`` whose ``status_code`` is the HTTP status the same refusal gets on the HTTP
routes, RESOURCE_EXHAUSTED and a live server's UNAVAILABLE (no bundle yet) ``ServerError`` (503), a
server that cannot be reached ``ConnectError`` (after ``retries`` waits for the channel) or, once
connected, ``TransportError``, DEADLINE_EXCEEDED ``RequestTimeoutError``. Nothing is retried once the server may have seen the request.
"""

from __future__ import annotations

import numpy as np

from sncm.clients import wire
from sncm.clients.client import poll_ready
from sncm.clients.errors import (
    ActClientError,
    ClientInputError,
    ConnectError,
    RequestRejectedError,
    RequestTimeoutError,
    ResponseDecodingError,
    ServerError,
    TransportError,
)
from sncm.clients.wire import ActResult, InferResult
from sncm.commands import Command, parse_command
from sncm.frame import FRAME_SHAPE, INPUT_IMAGE, INPUT_SPEED, OUTPUT_ACTION, PREDICTED_SPEED
from sncm.wire import OIP_COMMAND, OIP_CONSISTENCY, OIP_MODEL

DEFAULT_TARGET = "127.0.0.1:8001"
MAX_MESSAGE_BYTES = 64 * 1024 * 1024  # [bytes] the channel's receive limit (a batch of 64 frames is 3.4 MB)
# gRPC status -> the HTTP status the same refusal gets from sncm-serve's HTTP routes
HTTP_STATUS = {
    "INVALID_ARGUMENT": 400,
    "NOT_FOUND": 404,
    "FAILED_PRECONDITION": 400,
    "OUT_OF_RANGE": 400,
    "UNIMPLEMENTED": 501,
    "RESOURCE_EXHAUSTED": 503,
    "UNAVAILABLE": 503,
    "INTERNAL": 500,
    "UNKNOWN": 500,
}


def _grpc():
    try:
        import grpc

        from sncm.grpc_v2 import INFERENCE_SERVICE, messages
    except ImportError as exc:  # pragma: no cover - the grpc extra is in dev
        raise ActClientError(
            f"the gRPC client needs the grpc extra (pip install 'sncm[clients,grpc]'): {exc}"
        ) from None
    return grpc, INFERENCE_SERVICE, messages


class GrpcActClient:
    """Synchronous gRPC client of ``sncm-serve``. Use as a context manager, or call ``close()``.

    ``target`` is ``host:port`` (or ``grpc://host:port``); ``timeout`` [s] is each call's deadline;
    ``retries`` how often a call waits up to ``connect_timeout`` [s] for the channel to connect
    before ``ConnectError``."""

    def __init__(
        self,
        target: str = DEFAULT_TARGET,
        *,
        timeout: float = 10.0,
        connect_timeout: float = 2.0,
        retries: int = 3,
        agent_id: str | None = None,
    ) -> None:
        if not (timeout > 0 and connect_timeout > 0) or retries < 0:
            raise ClientInputError(
                f"timeouts must be > 0 s and retries >= 0, got {timeout}, {connect_timeout}, {retries}"
            )
        grpc, service, self._messages = _grpc()
        self._grpc = grpc
        self.target = target.removeprefix("grpc://")
        self.timeout, self.connect_timeout, self.retries = timeout, connect_timeout, retries
        self.agent_id = agent_id
        self.attempts = 0  # calls started (for tests and stats)
        self._channel = grpc.insecure_channel(
            self.target,
            options=[
                ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
                ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
            ],
        )
        self._rpc = {}
        for name in ("ModelInfer", "ModelReady", "ServerLive", "ModelMetadata"):
            req, resp = self._messages[f"{name}Request"], self._messages[f"{name}Response"]
            self._rpc[name] = self._channel.unary_unary(
                f"/{service}/{name}",
                request_serializer=req.SerializeToString,
                response_deserializer=resp.FromString,
            )
        self._connected = False

    def __enter__(self) -> GrpcActClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._channel.close()

    # -- calls -------------------------------------------------------------------------------------
    def _connect(self) -> None:
        if self._connected:
            return
        for attempt in range(self.retries + 1):
            try:
                self._grpc.channel_ready_future(self._channel).result(timeout=self.connect_timeout)
                self._connected = True
                return
            except self._grpc.FutureTimeoutError:
                if attempt == self.retries:
                    raise ConnectError(
                        f"gRPC {self.target}: could not connect after {attempt + 1} attempt(s) "
                        f"of {self.connect_timeout:g} s"
                    ) from None

    def _channel_up(self, wait_s: float = 0.05) -> bool:
        try:
            self._grpc.channel_ready_future(self._channel).result(timeout=wait_s)
            return True
        except self._grpc.FutureTimeoutError:
            return False

    def _call(self, name: str, request):
        self._connect()
        self.attempts += 1
        try:
            return self._rpc[name](request, timeout=self.timeout)
        except self._grpc.RpcError as exc:
            raise self._error(name, exc) from None

    def _error(self, name: str, exc) -> ActClientError:
        code = exc.code().name if exc.code() is not None else "UNKNOWN"
        detail = exc.details() or ""
        what = f"gRPC {name} ({code})"
        if code == "DEADLINE_EXCEEDED":
            return RequestTimeoutError(f"{what}: no answer within {self.timeout:g} s")
        if code == "UNAVAILABLE" and not self._channel_up():
            self._connected = False  # the server is gone (or never was): not its answer
            return TransportError(f"{what}: no connection to {self.target} ({detail[:120]})")
        status = HTTP_STATUS.get(code, 500)
        cls = RequestRejectedError if status < 500 else ServerError
        return cls(f"{what}: {detail}", status_code=status, error=detail)

    # -- the policy --------------------------------------------------------------------------------
    def infer_request(self, images, speeds, commands, *, agent_id: str | None = None, outputs=None):
        """The ModelInferRequest message (raw contents) for ``images`` (B, 88, 200, 3) uint8,
        ``speeds`` (B,) m/s and ``commands`` (B,); checked as ``ActClient.infer`` checks them."""
        imgs, spd, codes = wire.infer_tensors(images, speeds, commands)
        b = len(imgs)
        m = self._messages["ModelInferRequest"]
        tensor = m.InferInputTensor
        req = m(
            model_name=OIP_MODEL,
            inputs=[
                tensor(name=INPUT_IMAGE, datatype="UINT8", shape=[b, *FRAME_SHAPE]),
                tensor(name=INPUT_SPEED, datatype="FP32", shape=[b, 1]),
                tensor(name=OIP_COMMAND, datatype="INT32", shape=[b]),
            ],
            raw_input_contents=[
                np.ascontiguousarray(imgs).tobytes(),
                spd.astype("<f4").tobytes(),
                codes.tobytes(),
            ],
        )
        for name in outputs or ():
            req.outputs.add(name=name)
        agent = agent_id or self.agent_id
        if agent is not None:
            req.parameters["agent_id"].string_param = agent
        return req

    def _outputs(self, resp, batch: int) -> dict[str, np.ndarray]:
        raw = list(resp.raw_output_contents)
        if len(raw) != len(resp.outputs):
            raise ResponseDecodingError(
                f"gRPC ModelInfer: {len(raw)} raw outputs for {len(resp.outputs)} output tensors"
            )
        arrays = {}
        for out, blob in zip(resp.outputs, raw, strict=True):
            if out.datatype != "FP32":
                raise ResponseDecodingError(
                    f"gRPC ModelInfer: output {out.name!r} is {out.datatype}, not FP32"
                )
            arr = np.frombuffer(blob, dtype="<f4")
            if arr.size != int(np.prod(out.shape)) or (out.shape and out.shape[0] != batch):
                raise ResponseDecodingError(
                    f"gRPC ModelInfer: output {out.name!r} has {arr.size} values for shape {list(out.shape)}"
                    f" (batch {batch})"
                )
            arrays[out.name] = arr.reshape(tuple(out.shape))
        if OUTPUT_ACTION not in arrays or arrays[OUTPUT_ACTION].shape != (batch, 3):
            raise ResponseDecodingError(f"gRPC ModelInfer: no {OUTPUT_ACTION!r} of shape ({batch}, 3)")
        return arrays

    def infer(self, images, speeds, commands, *, agent_id: str | None = None) -> InferResult:
        """OIP infer over gRPC: ``actions`` (B, 3) and ``consistency`` (B,)."""
        req = self.infer_request(images, speeds, commands, agent_id=agent_id)
        resp = self._call("ModelInfer", req)
        arrays = self._outputs(resp, req.inputs[0].shape[0])  # the batch, as sent
        return InferResult(arrays[OUTPUT_ACTION], arrays.get(OIP_CONSISTENCY), resp.model_version)

    def act(self, frame, speed: float, command, *, agent_id: str | None = None) -> ActResult:
        """One frame (88, 200, 3) uint8 RGB, speed [m/s], command: ``ActClient.act``'s answer (with
        no ``command_probabilities``: the protocol has no such output)."""
        cmd = parse_command(command) if not isinstance(command, Command) else command
        frame = np.asarray(frame)
        if frame.shape != FRAME_SHAPE:
            raise ClientInputError(f"frame must be {FRAME_SHAPE} uint8 RGB, got {frame.dtype} {frame.shape}")
        resp = self._call("ModelInfer", self.infer_request(frame[None], [speed], [cmd], agent_id=agent_id))
        arrays = self._outputs(resp, 1)
        steer, throttle, brake = (float(x) for x in arrays[OUTPUT_ACTION][0])
        consistency = arrays.get(OIP_CONSISTENCY)
        speed_out = arrays.get(PREDICTED_SPEED)
        return ActResult(
            steer=steer,
            throttle=throttle,
            brake=brake,
            command=cmd,
            branch=int(cmd),
            consistency=float(consistency[0]) if consistency is not None else float("nan"),
            command_probabilities={},
            model_version=resp.model_version,
            agent_id=agent_id or self.agent_id,
            predicted_speed=float(speed_out[0]) if speed_out is not None else None,
        )

    # -- the rest ----------------------------------------------------------------------------------
    def live(self) -> bool:
        return bool(self._call("ServerLive", self._messages["ServerLiveRequest"]()).live)

    def ready(self) -> bool:
        """ModelReady for ``sncm``: False before a bundle is loaded."""
        return bool(self._call("ModelReady", self._messages["ModelReadyRequest"](name=OIP_MODEL)).ready)

    def model_metadata(self):
        """The ModelMetadataResponse message (names, shapes, ``properties``)."""
        return self._call("ModelMetadata", self._messages["ModelMetadataRequest"](name=OIP_MODEL))

    def wait_until_ready(self, timeout_s: float = 30.0, poll_s: float = 0.1) -> None:
        """Poll ModelReady until it holds; the last error (or ``ServerError``) after ``timeout_s``."""
        poll_ready(self.ready, f"gRPC {self.target}", timeout_s, poll_s)


__all__ = ["DEFAULT_TARGET", "GrpcActClient"]
