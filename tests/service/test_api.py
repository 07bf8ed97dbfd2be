"""The HTTP API on a real uvicorn server over the real tiny bundle: every /act form, batches, OIP."""

from __future__ import annotations

import json

import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families

from sncm.commands import COMMAND_NAMES
from sncm.service import METRIC_NAMES

from .conftest import b64, jpeg_bytes, png_bytes, road_frames

ATOL = 1e-5  # service vs direct onnxruntime: same graphs, batch composition may change float order


@pytest.fixture(scope="module")
def frames():
    return road_frames([-0.5, -0.2, 0.0, 0.2, 0.5, 0.7], seed=4)


def _action(body: dict) -> np.ndarray:
    return np.array([body["steer"], body["throttle"], body["brake"]], dtype=np.float32)


def test_every_act_form_returns_the_bundles_action(client, direct, frames):
    import io

    from PIL import Image

    for i, frame in enumerate(frames):
        cmd = COMMAND_NAMES[i % 4]
        speed = 1.5 + i
        want = direct.act(frame[None], [speed], [i % 4])[0]
        jpeg = jpeg_bytes(frame)
        want_jpeg = direct.act(np.asarray(Image.open(io.BytesIO(jpeg)))[None], [speed], [i % 4])[0]
        forms = {
            "json png": dict(json={"image": b64(png_bytes(frame)), "speed": speed, "command": cmd}),
            "json raw": dict(json={"image": b64(frame.tobytes()), "speed": speed, "command": i % 4 + 2}),
            "json raw explicit": dict(
                json={
                    "image": b64(frame.tobytes()),
                    "format": "raw",
                    "speed": speed,
                    "command": str(i % 4 + 2),
                }
            ),
            "binary raw": dict(
                content=frame.tobytes(),
                headers={"Content-Type": "application/octet-stream"},
                params={"speed": speed, "command": cmd},
            ),
            "binary png": dict(
                content=png_bytes(frame),
                headers={"Content-Type": "image/png"},
                params={"speed": speed, "command": i % 4 + 2},
            ),
        }
        for name, kw in forms.items():
            r = client.post("/act", **kw)
            assert r.status_code == 200, (name, r.text)
            body = r.json()
            assert np.allclose(_action(body), want, atol=ATOL), name
            assert body["command"] == cmd and body["branch"] == i % 4 and body["command_code"] == i % 4 + 2
            assert body["model_version"] == "tiny"
            assert 0.0 <= body["consistency"] <= 1.0
            assert body["consistency"] == pytest.approx(body["command_probabilities"][cmd])
            assert sum(body["command_probabilities"].values()) == pytest.approx(1.0)
        for kw in (
            dict(json={"image": b64(jpeg), "speed": speed, "command": cmd, "agent_id": "car-7"}),
            dict(
                content=jpeg,
                headers={"Content-Type": "image/jpeg"},
                params={"speed": speed, "command": cmd, "agent_id": "car-7"},
            ),
        ):
            r = client.post("/act", **kw)
            assert r.status_code == 200, r.text
            assert np.allclose(_action(r.json()), want_jpeg, atol=ATOL)
            assert r.json()["agent_id"] == "car-7"


def test_mixed_command_batch_goes_to_each_frames_branch(client, direct, frames):
    cmds = [0, 1, 2, 3, 2, 1]
    body = {
        "frames": [
            {"image": b64(png_bytes(f)), "speed": 4.0, "command": COMMAND_NAMES[c]}
            for f, c in zip(frames, cmds, strict=True)
        ]
    }
    r = client.post("/act/batch", json=body)
    assert r.status_code == 200, r.text
    got = np.array([_action(a) for a in r.json()["actions"]])
    assert np.allclose(got, direct.act(frames, [4.0] * 6, cmds), atol=ATOL)
    # and not what any other branch would have said
    for wrong in range(4):
        other = direct.act(frames, [4.0] * 6, [wrong] * 6)
        differs = [c != wrong for c in cmds]
        assert not np.allclose(got[differs], other[differs], atol=1e-3)
    assert [a["branch"] for a in r.json()["actions"]] == cmds


def _oip_json(frames, speeds, codes, binary_out=False):
    b = len(frames)
    return {
        "id": "req-1",
        "inputs": [
            {"name": "image", "datatype": "UINT8", "shape": [b, 88, 200, 3], "data": frames.ravel().tolist()},
            {"name": "speed", "datatype": "FP32", "shape": [b, 1], "data": list(speeds)},
            {"name": "command", "datatype": "INT32", "shape": [b], "data": list(codes)},
        ],
        "outputs": [{"name": "action", "parameters": {"binary_data": binary_out}}],
    }


def test_oip_metadata_health_and_json_infer(client, direct, frames):
    assert client.get("/v2/health/live").json() == {"live": True}
    assert client.get("/v2/health/ready").status_code == 200
    meta = client.get("/v2/models/sncm").json()
    assert meta["name"] == "sncm" and meta["versions"] == ["tiny"]
    assert {i["name"]: (i["datatype"], i["shape"]) for i in meta["inputs"]} == {
        "image": ("UINT8", [-1, 88, 200, 3]),
        "speed": ("FP32", [-1, 1]),
        "command": ("INT32", [-1]),
    }
    assert "binary_tensor_data" in client.get("/v2").json()["extensions"]
    codes = [2, 3, 4, 5, 0, 3]  # 0 = REACH_GOAL -> follow_lane
    big = client.post("/v2/models/sncm/infer", json=_oip_json(frames, [3.0] * 6, codes))
    assert big.status_code == 413 and "binary tensor extension" in big.json()["error"]  # JSON: a few frames
    frames, codes = frames[[4]], [0]  # one frame: the JSON form's limit (batches: the binary extension)
    r = client.post("/v2/models/sncm/infer", json=_oip_json(frames, [3.0], codes))
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["id"] == "req-1" and out["model_name"] == "sncm" and out["model_version"] == "tiny"
    (action,) = out["outputs"]
    assert action["name"] == "action" and action["datatype"] == "FP32" and action["shape"] == [1, 3]
    want = direct.act(frames, [3.0], [0])
    assert np.allclose(np.array(action["data"]).reshape(1, 3), want, atol=ATOL)
    r = client.post("/v2/models/sncm/versions/tiny/infer", json=_oip_json(frames[:1], [3.0], [4]))
    assert r.status_code == 200


def test_oip_binary_tensor_extension_both_ways(client, direct, frames):
    b = len(frames)
    speeds = np.linspace(0, 10, b, dtype=np.float32).reshape(b, 1)
    codes = np.array([5, 4, 3, 2, 2, 4], dtype=np.int32)
    header = {
        "inputs": [
            {
                "name": "image",
                "datatype": "UINT8",
                "shape": [b, 88, 200, 3],
                "parameters": {"binary_data_size": frames.nbytes},
            },
            {
                "name": "speed",
                "datatype": "FP32",
                "shape": [b, 1],
                "parameters": {"binary_data_size": speeds.nbytes},
            },
            {
                "name": "command",
                "datatype": "INT32",
                "shape": [b],
                "parameters": {"binary_data_size": codes.nbytes},
            },
        ],
        "outputs": [{"name": "action", "parameters": {"binary_data": True}}, {"name": "consistency"}],
    }
    head = json.dumps(header).encode()
    body = head + frames.tobytes() + speeds.tobytes() + codes.tobytes()
    r = client.post(
        "/v2/models/sncm/infer",
        content=body,
        headers={
            "Inference-Header-Content-Length": str(len(head)),
            "Content-Type": "application/octet-stream",
        },
    )
    assert r.status_code == 200, r.text
    n = int(r.headers["Inference-Header-Content-Length"])
    doc = json.loads(r.content[:n])
    action, consistency = doc["outputs"]
    assert action["parameters"]["binary_data_size"] == b * 3 * 4 and "data" not in action
    got = np.frombuffer(r.content[n:], dtype="<f4").reshape(b, 3)
    assert len(r.content) == n + b * 12
    assert np.allclose(got, direct.act(frames, speeds.ravel(), codes - 2), atol=ATOL)
    assert len(consistency["data"]) == b and all(0 <= p <= 1 for p in consistency["data"])


def test_metrics_parse_and_name_every_exported_family(client):
    client.post("/act", json={"image": "???", "speed": 1, "command": "left"})  # one invalid request
    r = client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    families = {f.name: f for f in text_string_to_metric_families(r.text)}
    # the parser names counters without _total
    exposed = {n.removesuffix("_total") for n in METRIC_NAMES}
    assert exposed <= set(families), exposed - set(families)
    samples = {
        (s.name, tuple(sorted(s.labels.items()))): s.value for f in families.values() for s in f.samples
    }
    assert samples[("sncm_ready", ())] == 1.0
    assert samples[("sncm_requests_total", (("command", "left"), ("outcome", "invalid")))] >= 1
    assert any(k[0] == "sncm_requests_total" and ("outcome", "ok") in k[1] for k in samples)
    assert samples[("sncm_monitor_window_samples", ())] == 200
    for c in COMMAND_NAMES:
        assert samples[("sncm_drift_threshold", (("command", c),))] > 0
    info = [k for k in samples if k[0] == "sncm_model_info"]
    assert info and ("model_version", "tiny") in info[0][1]
    assert samples[("sncm_batch_size_frames_count", ())] >= 1
    assert any(k[0] == "sncm_request_duration_seconds_bucket" and ("route", "/act") in k[1] for k in samples)


def test_monitor_dashboard_and_docs(client):
    mon = client.get("/monitor").json()
    assert set(mon["commands"]) == set(COMMAND_NAMES) and mon["window"] == 200
    c = mon["commands"]["left"]
    assert len(c["prior"]) == 200 and len(c["histogram"]) == 200 and c["threshold"] > 0
    assert mon["model"]["model_version"] == "tiny" and mon["traffic"]["frames_served_total"] > 0
    assert mon["traffic"]["history"] and len(mon["traffic"]["history"][-1]) == 4  # [t, req/s, p50, p99]
    assert mon["traffic"]["requests_per_s"] > 0
    page = client.get("/dashboard")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    assert client.get("/docs").status_code == 200
    spec = client.get("/openapi.json").json()
    assert "/act" in spec["paths"] and "/v2/models/{model_name}/infer" in spec["paths"]
    act_body = spec["paths"]["/act"]["post"]["requestBody"]["content"]
    assert {"application/json", "application/octet-stream", "image/png", "image/jpeg"} <= set(act_body)


def test_dashboard_loads_nothing_from_outside(client):
    import re

    from sncm.service.routes import STATIC_DIR

    files = sorted(STATIC_DIR.iterdir())
    assert {f.name for f in files} >= {"dashboard.html", "dashboard.js", "dashboard.css"}
    for f in files:
        text = f.read_text()
        assert not re.search(r"(https?:)?//[a-z0-9.-]+\.[a-z]{2,}", text, re.I), (
            f"{f.name} references an outside URL"
        )
        assert client.get(f"/static/{f.name}").status_code == 200
    html = (STATIC_DIR / "dashboard.html").read_text()
    for ref in re.findall(r'(?:src|href)="([^"]+)"', html):
        assert ref.startswith("/"), ref
        assert client.get(ref).status_code == 200, ref
