"""The standard KServe v2 / Triton HTTP client (``tritonclient.http``, unchanged) against sncm-serve.

That client sends infer bodies without a ``Content-Type`` (JSON and binary alike) and without an
``Origin``: the server reads them as the reference servers do. A cross-origin request without a type
is still refused (the CORS guard, routes.check_oip_body_type).
"""

from __future__ import annotations

import json

import httpx
import numpy as np
import pytest
import tritonclient.http as httpclient  # the dev extra: make test always has it

from sncm.commands import CIL_CODES, COMMAND_NAMES
from sncm.runtime import parity_frames

from .conftest import road_frames


@pytest.fixture(scope="module")
def triton(server):
    c = httpclient.InferenceServerClient(url=server.url.removeprefix("http://"), connection_timeout=30)
    yield c
    c.close()


def _inputs(images, speeds, commands, binary: bool):
    tensors = [
        httpclient.InferInput("image", list(images.shape), "UINT8"),
        httpclient.InferInput("speed", [len(speeds), 1], "FP32"),
        httpclient.InferInput("command", [len(commands)], "INT32"),
    ]
    tensors[0].set_data_from_numpy(images, binary_data=binary)
    tensors[1].set_data_from_numpy(np.asarray(speeds, np.float32).reshape(-1, 1), binary_data=binary)
    tensors[2].set_data_from_numpy(np.asarray(commands, np.int32), binary_data=binary)
    return tensors


def test_health_ready_and_metadata(triton, server):
    assert triton.is_server_live() and triton.is_server_ready()
    assert triton.is_model_ready("sncm")
    meta = triton.get_model_metadata("sncm")
    assert meta["name"] == "sncm" and meta["versions"] == ["tiny"]
    assert {i["name"]: i["datatype"] for i in meta["inputs"]} == {
        "image": "UINT8",
        "speed": "FP32",
        "command": "INT32",
    }
    # how the model runs, said where an OIP client looks
    assert meta["parameters"]["precision"] == "fp32" and meta["parameters"]["backend"] == "onnxruntime"
    assert triton.get_server_metadata()["name"]


@pytest.mark.parametrize("binary", [False, True], ids=["json", "binary"])
def test_infer_matches_the_runner(triton, direct, binary):
    # the JSON form carries one frame (its body cap, service/README), the binary form a batch
    n = 4 if binary else 1
    images = road_frames(np.linspace(-0.4, 0.4, 4), seed=7)[:n]
    speeds = np.array([1.0, 3.0, 5.0, 7.0], np.float32)[:n]
    commands = [CIL_CODES[name] for name in COMMAND_NAMES][:n]
    outputs = [httpclient.InferRequestedOutput("action", binary_data=binary)]
    result = triton.infer("sncm", _inputs(images, speeds, commands, binary), outputs=outputs, request_id="t1")
    got = result.as_numpy("action")
    want = direct.act(images, speeds, np.arange(n))
    assert got.shape == (n, 3) and np.allclose(got, want, atol=1e-5)
    assert result.get_response()["id"] == "t1"


def test_the_client_really_sends_no_content_type(server):
    """What makes this test worth having: the body tritonclient builds, posted as it posts it (no type)."""
    images, speeds = parity_frames(1)
    body, json_size = httpclient.InferenceServerClient.generate_request_body(
        _inputs(images, speeds, [3], binary=True)
    )
    assert json_size is not None  # binary: the header length travels in Inference-Header-Content-Length
    with httpx.Client(base_url=server.url) as c:
        request = c.build_request(
            "POST",
            "/v2/models/sncm/infer",
            content=body,
            headers={"Inference-Header-Content-Length": str(json_size)},
        )
        assert "content-type" not in request.headers
        assert c.send(request).status_code == 200
        # the same body from a page on another site: refused before it reaches the model
        before = c.get("/metrics").text
        r = c.post(
            "/v2/models/sncm/infer",
            content=body,
            headers={"Inference-Header-Content-Length": str(json_size), "Origin": "http://evil.example"},
        )
        assert r.status_code == 415 and "Origin" in r.json()["error"]
        assert _ok_frames(c.get("/metrics").text) == _ok_frames(before)
        # a JSON body with no type and no Origin is read as JSON (its errors are JSON errors: 422)
        r = c.post("/v2/models/sncm/infer", content=json.dumps({"inputs": []}).encode())
        assert r.status_code == 422, r.text
        # an explicit type other than the two is still 415, Origin or not
        r = c.post("/v2/models/sncm/infer", content=b"{}", headers={"Content-Type": "text/plain"})
        assert r.status_code == 415


def _ok_frames(metrics: str) -> float:
    total = 0.0
    for line in metrics.splitlines():
        if line.startswith("sncm_frames_total") and 'outcome="ok"' in line:
            total += float(line.rsplit(" ", 1)[1])
    return total
