"""The Open Inference Protocol over gRPC, driven by the standard client (``tritonclient.grpc``,
unchanged) against a real server (uvicorn + grpc.aio in one process, over the tiny bundle)."""

from __future__ import annotations

import subprocess
import sys
import time

import grpc
import httpx
import numpy as np
import pytest
import tritonclient.grpc as grpcclient  # the dev extra: make test always has it
from google.protobuf import descriptor_pb2
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tritonclient.grpc import service_pb2, service_pb2_grpc
from tritonclient.utils import InferenceServerException

from sncm import grpc_v2
from sncm.commands import CIL_CODES, COMMAND_NAMES
from sncm.errors import SNCMError
from sncm.grpc_v2 import HEALTH_SERVICE, INFERENCE_SERVICE, messages
from sncm.service import oip
from sncm.service.grpc_server import CONTENTS_FIELD, grpc_status, infer_header

from .conftest import road_frames, serve, settings_for


@pytest.fixture(scope="module")
def served(tiny_bundle):
    with serve(settings_for(tiny_bundle, grpc_port=0)) as s:
        yield s


@pytest.fixture(scope="module")
def target(served):
    return f"127.0.0.1:{served.app.state.grpc_port}"


@pytest.fixture(scope="module")
def triton(target):
    c = grpcclient.InferenceServerClient(url=target)
    yield c
    c.close()


@pytest.fixture(scope="module")
def channel(target):
    with grpc.insecure_channel(target) as ch:
        yield ch


def _frames(n: int):
    images = road_frames(np.linspace(-0.4, 0.4, 4), seed=7)[:n]
    speeds = np.array([1.0, 3.0, 5.0, 7.0], np.float32)[:n]
    codes = np.array([CIL_CODES[name] for name in COMMAND_NAMES], np.int32)[:n]
    return images, speeds, codes


def _inputs(images, speeds, codes):
    tensors = [
        grpcclient.InferInput("image", list(images.shape), "UINT8"),
        grpcclient.InferInput("speed", [len(speeds), 1], "FP32"),
        grpcclient.InferInput("command", [len(codes)], "INT32"),
    ]
    tensors[0].set_data_from_numpy(images)
    tensors[1].set_data_from_numpy(speeds.reshape(-1, 1))
    tensors[2].set_data_from_numpy(codes)
    return tensors


def test_health_ready_and_metadata(triton):
    assert triton.is_server_live() and triton.is_server_ready() and triton.is_model_ready("sncm")
    meta = triton.get_model_metadata("sncm", as_json=True)
    assert meta["name"] == "sncm" and meta["versions"] == ["tiny"] and meta["platform"] == "onnxruntime_onnx"
    assert {i["name"]: (i["datatype"], i["shape"]) for i in meta["inputs"]} == {
        "image": ("UINT8", ["-1", "88", "200", "3"]),  # int64 shapes travel as strings in protobuf JSON
        "speed": ("FP32", ["-1", "1"]),
        "command": ("INT32", ["-1"]),
    }
    assert "properties" not in meta  # Triton's proto lacks the OIP's map (field 6): its client drops it
    server = triton.get_server_metadata(as_json=True)
    assert server["name"] == "sncm-serve" and "binary_tensor_data" in server["extensions"]


def test_model_metadata_properties_say_how_the_model_runs(channel):
    call = channel.unary_unary(
        f"/{INFERENCE_SERVICE}/ModelMetadata",
        request_serializer=messages["ModelMetadataRequest"].SerializeToString,
        response_deserializer=messages["ModelMetadataResponse"].FromString,
    )
    props = call(messages["ModelMetadataRequest"](name="sncm"), timeout=30).properties
    assert props["backend"] == "onnxruntime" and props["precision"] == "fp32" and props["cpu_class"]


def test_raw_contents_infer_equals_the_http_route_exactly(triton, served):
    images, speeds, codes = _frames(4)
    result = triton.infer("sncm", _inputs(images, speeds, codes), request_id="g1")
    got = result.as_numpy("action")
    assert result.get_response().id == "g1" and result.as_numpy("consistency").shape == (4,)
    with httpx.Client(base_url=served.url, timeout=30) as c:  # the binary /act form, frame by frame
        want = np.array(
            [
                [
                    (
                        r := c.post(
                            "/act",
                            content=images[i].tobytes(),
                            params={"speed": float(speeds[i]), "command": int(codes[i])},
                            headers={"Content-Type": "application/octet-stream"},
                        ).json()
                    )["steer"],
                    r["throttle"],
                    r["brake"],
                ]
                for i in range(4)
            ],
            np.float32,
        )
    assert got.shape == (4, 3) and np.array_equal(got, want)


def test_stream_infer_answers_in_order_with_errors_in_band(triton):
    """Triton's ModelStreamInfer through tritonclient's own stream: one answer per request in order,
    each equal to unary infer's; a refused request is an error on its answer and the stream goes on."""
    import queue

    images, speeds, codes = _frames(4)
    answers: queue.Queue = queue.Queue()
    triton.start_stream(callback=lambda result, error: answers.put((result, error)))
    try:
        for i in range(4):
            one = _inputs(images[i : i + 1], speeds[i : i + 1], codes[i : i + 1])
            triton.async_stream_infer("sncm", one, request_id=f"s{i}")
            if i == 1:  # a bad one in the middle: speed out of range
                bad = _inputs(images[:1], np.array([1e6], np.float32), codes[:1])
                triton.async_stream_infer("sncm", bad, request_id="bad")
        got = [answers.get(timeout=30) for _ in range(5)]
    finally:
        triton.stop_stream()
    errors = [e for _, e in got if e is not None]
    assert len(errors) == 1 and "speed" in str(errors[0])
    ok = [r for r, e in got if e is None]
    assert [r.get_response().id for r in ok] == ["s0", "s1", "s2", "s3"]
    unary = triton.infer("sncm", _inputs(images, speeds, codes)).as_numpy("action")
    assert np.array_equal(np.concatenate([r.as_numpy("action") for r in ok]), unary)


def test_typed_contents_and_requested_outputs(channel, triton):
    images, speeds, codes = _frames(2)
    req = service_pb2.ModelInferRequest(model_name="sncm", id="typed")
    for name, dtype, shape in (
        ("image", "UINT8", images.shape),
        ("speed", "FP32", (2, 1)),
        ("command", "INT32", (2,)),
    ):
        t = req.inputs.add(name=name, datatype=dtype, shape=list(shape))
        if name == "image":
            t.contents.uint_contents.extend(images.ravel().tolist())
        elif name == "speed":
            t.contents.fp32_contents.extend(speeds.tolist())
        else:
            t.contents.int_contents.extend(codes.tolist())
    req.outputs.add(name="action")
    resp = service_pb2_grpc.GRPCInferenceServiceStub(channel).ModelInfer(req, timeout=30)
    assert [o.name for o in resp.outputs] == ["action"] and resp.id == "typed"
    typed = np.frombuffer(resp.raw_output_contents[0], "<f4").reshape(2, 3)
    raw = triton.infer("sncm", _inputs(images, speeds, codes)).as_numpy("action")
    assert np.array_equal(typed, raw)


@pytest.mark.parametrize(
    "change, field",
    [
        (lambda r: r.inputs[0].shape.__setitem__(1, 87), "image"),
        (lambda r: setattr(r.inputs[1], "datatype", "BYTES"), "inputs.1"),
        (lambda r: r.raw_input_contents.__delitem__(2), "raw_input_contents"),
        (lambda r: r.inputs[2].shape.__setitem__(0, -3), "inputs.2"),
        (lambda r: setattr(r, "id", "x" * 300), "id"),
    ],
    ids=["shape", "datatype", "missing-raw", "negative-dim", "long-id"],
)
def test_malformed_requests_are_invalid_argument_naming_the_field(channel, change, field):
    images, speeds, codes = _frames(1)
    req = service_pb2.ModelInferRequest(model_name="sncm")
    for name, dtype, arr in (
        ("image", "UINT8", images),
        ("speed", "FP32", speeds.reshape(1, 1)),
        ("command", "INT32", codes),
    ):
        req.inputs.add(name=name, datatype=dtype, shape=list(arr.shape))
        req.raw_input_contents.append(np.ascontiguousarray(arr).tobytes())
    change(req)
    with pytest.raises(grpc.RpcError) as err:
        service_pb2_grpc.GRPCInferenceServiceStub(channel).ModelInfer(req, timeout=30)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT, err.value.details()
    assert field in err.value.details()


def test_bytes_that_are_no_message_unknown_models_and_other_rpcs(channel, triton):
    infer = channel.unary_unary(f"/{INFERENCE_SERVICE}/ModelInfer")  # raw bytes in, raw bytes out
    with pytest.raises(grpc.RpcError) as err:
        infer(b"\xff\xff\xff\xff not protobuf", timeout=30)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT and "request" in err.value.details()
    with pytest.raises(InferenceServerException) as unknown:
        triton.get_model_metadata("resnet")
    assert unknown.value.status() == "StatusCode.NOT_FOUND"
    with pytest.raises(InferenceServerException) as other:
        triton.get_model_repository_index()  # a Triton RPC this server does not have
    assert other.value.status() == "StatusCode.UNIMPLEMENTED"


def test_health_service_answers_as_the_http_probes(channel):
    check = channel.unary_unary(
        f"/{HEALTH_SERVICE}/Check",
        request_serializer=messages["HealthCheckRequest"].SerializeToString,
        response_deserializer=messages["HealthCheckResponse"].FromString,
    )
    status = messages["HealthCheckResponse"].ServingStatus
    assert check(messages["HealthCheckRequest"](service=""), timeout=10).status == status.Value("SERVING")
    served = check(messages["HealthCheckRequest"](service=INFERENCE_SERVICE), timeout=10)
    assert served.status == status.Value("SERVING")
    unknown = check(messages["HealthCheckRequest"](service="nope"), timeout=10)
    assert unknown.status == status.Value("SERVICE_UNKNOWN")


def test_calls_are_counted_by_method_and_code(served, triton):
    triton.is_server_live()
    text = httpx.get(served.url + "/metrics").text
    assert 'sncm_grpc_requests_total{code="OK",method="ServerLive"}' in text
    assert "sncm_grpc_duration_seconds_bucket" in text


def test_the_committed_descriptor_set_is_the_proto_files():
    pytest.importorskip("grpc_tools", reason="grpcio-tools (dev extra) compiles the .proto files")
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "grpc_tools.protoc",
            "-I.",
            "--descriptor_set_out=/dev/stdout",
            *grpc_v2.PROTO_FILES,
        ],
        cwd=grpc_v2.HERE,
        capture_output=True,
        check=True,
    ).stdout
    fresh = descriptor_pb2.FileDescriptorSet.FromString(out)
    committed = descriptor_pb2.FileDescriptorSet.FromString(grpc_v2.DESCRIPTOR_SET.read_bytes())
    assert fresh == committed, "sncm/grpc_v2/*.proto changed: run `make proto` and commit protocol.desc"
    # the wire facts the standard client relies on: same full names and field numbers as its own stubs
    ours = {m.name: {f.name: f.number for f in m.field} for m in committed.file[0].message_type}
    theirs = service_pb2.DESCRIPTOR.message_types_by_name
    for name, fields in ours.items():
        common = {f.name: f.number for f in theirs[name].fields if f.name in fields}
        extra = set(fields) - set(common)
        assert common == {k: v for k, v in fields.items() if k in common}, name
        assert extra == ({"properties"} if name == "ModelMetadataResponse" else set()), (name, extra)


FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
DATATYPES = st.sampled_from(["UINT8", "INT32", "INT64", "FP32", "FP64", "BYTES", "BOOL", "", "uint8"])
TENSOR = st.fixed_dictionaries(
    {
        "name": st.sampled_from(["image", "speed", "command", "", "other"]),
        "datatype": DATATYPES,
        "shape": st.lists(st.integers(-(2**40), 2**40) | st.integers(0, 90), max_size=6),
        "typed": st.lists(st.integers(0, 300), max_size=20),
        "raw": st.binary(max_size=64),
    }
)


@FUZZ
@given(
    st.lists(TENSOR, max_size=4),
    st.booleans(),
    st.text(max_size=300),
    st.lists(st.sampled_from(["action", "consistency", "nope", ""]), max_size=3),
)
def test_any_infer_message_is_parsed_or_refused_as_invalid_argument(tensors, as_raw, rid, outputs):
    """hypothesis over the ModelInferRequest fields: the gRPC conversion plus the HTTP route's
    validation returns frames or raises a 4xx SNCMError (INVALID_ARGUMENT / RESOURCE_EXHAUSTED on
    the wire), nothing else, quickly."""
    req = messages["ModelInferRequest"](model_name="sncm", id=rid)
    for t in tensors:
        msg = req.inputs.add(name=t["name"], datatype=t["datatype"], shape=t["shape"])
        if as_raw:
            req.raw_input_contents.append(t["raw"])
        elif t["datatype"] in CONTENTS_FIELD:
            values = t["typed"] if t["datatype"] != "FP32" else [float(v) for v in t["typed"]]
            getattr(msg.contents, CONTENTS_FIELD[t["datatype"]]).extend(values)
    for name in outputs:
        req.outputs.add(name=name)
    t0 = time.perf_counter()
    try:
        parsed = oip.parse_infer_header(*infer_header(req), max_frames=32)
        assert len(parsed.frames) >= 1
    except SNCMError as exc:
        assert 400 <= exc.status_code < 500, exc
        assert grpc_status(exc) in (grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.RESOURCE_EXHAUSTED)
    assert time.perf_counter() - t0 < 1.0


def test_timestamps_travel_in_the_request_parameters(triton, served):
    """gRPC's parameters map carries agent_id and timestamp as OIP's JSON does: a number for one
    frame, a comma-separated string for several; a wrong count is INVALID_ARGUMENT naming the field."""
    images, speeds, codes = _frames(2)
    before = httpx.get(served.url + "/monitor").json()["passages"]["timing"]["timestamped"]
    triton.infer(
        "sncm", _inputs(images[:1], speeds[:1], codes[:1]), parameters={"agent_id": "g-car", "timestamp": 4.0}
    )
    triton.infer(
        "sncm", _inputs(images, speeds, codes), parameters={"agent_id": "g-car", "timestamp": "4.05,4.1"}
    )
    after = httpx.get(served.url + "/monitor").json()["passages"]["timing"]["timestamped"]
    assert after == before + 3
    with pytest.raises(InferenceServerException, match="parameters.timestamp"):
        triton.infer(
            "sncm", _inputs(images, speeds, codes), parameters={"agent_id": "g-car", "timestamp": 5.0}
        )
    with pytest.raises(InferenceServerException, match="goes back"):
        triton.infer(
            "sncm",
            _inputs(images[:1], speeds[:1], codes[:1]),
            parameters={"agent_id": "g-car", "timestamp": 1.0},
        )
