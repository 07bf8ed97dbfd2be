"""GrpcActClient against the real ``sncm-serve --grpc-port`` (a subprocess, tiny bundle): its answers
equal the HTTP client's for the same frames, its agent id reaches the monitor, and every failure is
one of the client's errors."""

from __future__ import annotations

import numpy as np
import pytest

from sncm.clients import ActClient, ClientInputError, ConnectError, RequestRejectedError
from sncm.clients.grpc_client import GrpcActClient
from sncm.clients.serve import ServeProcess, free_port
from sncm.commands import COMMAND_NAMES

pytest.importorskip("grpc", reason="the grpc extra (in dev: make test has it)")


@pytest.fixture(scope="module")
def both(tiny_bundle, tmp_path_factory):
    """One server process answering on HTTP and gRPC."""
    log = tmp_path_factory.mktemp("serve_grpc") / "serve.log"
    with ServeProcess(
        tiny_bundle,
        log_path=log,
        extra_args=("--max-wait-ms", "0", "--backend", "onnxruntime"),
        grpc=True,
    ) as server:
        with ActClient(server.url, binary=True) as http, GrpcActClient(server.grpc_target) as grpc_client:
            yield server, http, grpc_client


def test_act_over_grpc_equals_act_over_http(both, frames):
    _, http, grpc_client = both
    assert grpc_client.live() and grpc_client.ready()
    for i, command in enumerate(COMMAND_NAMES):
        a = http.act(frames[i], 3.0 + i, command)
        b = grpc_client.act(frames[i], 3.0 + i, command)
        assert (b.steer, b.throttle, b.brake) == (a.steer, a.throttle, a.brake)  # bit for bit
        assert b.branch == a.branch and b.command == a.command
        assert b.consistency == pytest.approx(a.consistency, abs=1e-6)  # float32 on the wire
        assert b.model_version == a.model_version and b.predicted_speed is None  # the tiny bundle has no head


def test_infer_batch_equals_the_http_oip_route(both, frames):
    _, http, grpc_client = both
    speeds, commands = [1.0, 2.0, 5.0, 8.0], ["left", "right", "straight", "follow_lane"]
    a = http.infer(frames, speeds, commands)
    b = grpc_client.infer(frames, speeds, commands)
    np.testing.assert_array_equal(b.actions, a.actions)
    np.testing.assert_array_equal(b.consistency, a.consistency)


def test_agent_id_parameter_reaches_the_monitor(both, frames):
    server, http, _ = both
    with GrpcActClient(server.grpc_target, agent_id="grpc-car-7") as c:
        for i in range(3):
            c.act(frames[i], 6.0, "follow_lane")
    agents = {a["agent"]: a for a in http.monitor()["agents"]}
    assert agents["grpc-car-7"]["observed"] + agents["grpc-car-7"]["left_out"] == 3


def test_refusals_are_client_errors_naming_the_field(both, frames):
    _, _, grpc_client = both
    with pytest.raises(ClientInputError):
        grpc_client.act(frames[0][:10], 1.0, "left")  # caught before anything is sent
    req = grpc_client.infer_request(frames[:1], [1.0], ["left"], outputs=["predicted_speed"])
    with pytest.raises(RequestRejectedError) as info:
        grpc_client._call("ModelInfer", req)
    assert (
        info.value.status_code == 400 and "outputs.0" in info.value.error and "speed head" in info.value.error
    )
    req = grpc_client.infer_request(frames[:1], [1.0], ["left"])
    req.parameters["agent_id"].string_param = "x" * 200
    with pytest.raises(RequestRejectedError) as info:
        grpc_client._call("ModelInfer", req)
    assert "parameters.agent_id" in info.value.error


def test_no_server_is_a_connect_error():
    with GrpcActClient(f"127.0.0.1:{free_port()}", connect_timeout=0.2, retries=1) as c:
        with pytest.raises(ConnectError, match="2 attempt"):
            c.act(np.zeros((88, 200, 3), np.uint8), 0.0, "left")
