"""Every bad input gets a 4xx JSON error naming the problem, never a 5xx, and the server keeps serving."""

from __future__ import annotations

import json
import socket
import tempfile
from pathlib import Path

import httpx
import numpy as np
import pytest

from sncm.service.app import ACT_BODY_LIMIT

from .conftest import ADMIN_TOKEN, b64, png_bytes, road_frames, serve, settings_for
from .test_decode import png_bomb

FRAME = road_frames([0.1])[0]
GOOD = {"image": b64(png_bytes(FRAME)), "speed": 3.0, "command": "left"}
RAW = "application/octet-stream"


def _with(**kw):
    return {**GOOD, **kw}


def _without(key):
    return {k: v for k, v in GOOD.items() if k != key}


def _grey_png():
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.zeros((88, 200), np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def _oip(**override):
    doc = {
        "inputs": [
            {"name": "image", "datatype": "UINT8", "shape": [1, 88, 200, 3], "data": FRAME.ravel().tolist()},
            {"name": "speed", "datatype": "FP32", "shape": [1, 1], "data": [2.0]},
            {"name": "command", "datatype": "INT32", "shape": [1], "data": [3]},
        ]
    }
    for i, spec in override.items():
        doc["inputs"][int(i[1:])].update(spec)
    return doc


# (case, request kwargs, expected status, words the error must contain)
CASES = [
    ("bad base64", dict(json=_with(image="@@not base64@@")), 422, ["image", "base64"]),
    ("wrong frame size", dict(json=_with(image=b64(b"\0" * 1000))), 422, ["52800", "1000"]),
    (
        "wrong PNG size",
        dict(json=_with(image=b64(png_bytes(np.zeros((44, 100, 3), np.uint8))))),
        422,
        ["100x44"],
    ),
    (
        "PNG bomb",
        dict(json=_with(image=b64(png_bomb(6000, 6000)))),
        422,
        ["6000x6000", "nothing was decoded"],
    ),
    ("PNG bomb header", dict(json=_with(image=b64(png_bomb(100_000, 100_000, rows=1)))), 422, ["PNG"]),
    ("grey PNG", dict(json=_with(image=b64(_grey_png()))), 422, ["mode is L"]),
    ("unknown command", dict(json=_with(command="fly")), 422, ["command", "fly"]),
    ("unknown CIL code", dict(json=_with(command=7)), 422, ["command", "7"]),
    ("boolean command", dict(json=_with(command=True)), 422, ["command"]),
    (
        "NaN speed",
        dict(content=json.dumps(_with(speed=float("nan"))), headers={"Content-Type": "application/json"}),
        422,
        ["speed", "finite"],
    ),
    (
        "infinite speed",
        dict(content=json.dumps(_with(speed=float("inf"))), headers={"Content-Type": "application/json"}),
        422,
        ["speed", "finite"],
    ),
    ("negative speed", dict(json=_with(speed=-1.0)), 422, ["speed", "greater than or equal to 0"]),
    ("string speed", dict(json=_with(speed="fast")), 422, ["speed"]),
    ("absurd speed", dict(json=_with(speed=1e308)), 422, ["speed", "less than or equal to 100"]),
    (
        "deeply nested JSON",
        dict(content=b"[" * 200_000, headers={"Content-Type": "application/json"}),
        422,
        ["body"],
    ),
    ("missing image", dict(json=_without("image")), 422, ["image", "required"]),
    ("missing speed", dict(json=_without("speed")), 422, ["speed", "required"]),
    ("missing command", dict(json=_without("command")), 422, ["command", "required"]),
    ("unknown field", dict(json=_with(steer=0.3)), 422, ["steer", "not permitted"]),
    ("not an object", dict(json=[1, 2, 3]), 422, ["body"]),
    (
        "not JSON",
        dict(content=b"{image:", headers={"Content-Type": "application/json"}),
        422,
        ["body", "JSON"],
    ),
    ("empty body", dict(content=b"", headers={"Content-Type": "application/json"}), 422, ["empty body"]),
    (
        "wrong content type",
        dict(content=b"hello", headers={"Content-Type": "text/plain"}),
        415,
        ["Content-Type", "text/plain"],
    ),
    ("form body", dict(data={"speed": "1"}), 415, ["Content-Type"]),
    (
        "binary without speed",
        dict(content=FRAME.tobytes(), headers={"Content-Type": RAW}, params={"command": "left"}),
        422,
        ["speed", "missing"],
    ),
    (
        "binary NaN speed",
        dict(
            content=FRAME.tobytes(), headers={"Content-Type": RAW}, params={"speed": "nan", "command": "left"}
        ),
        422,
        ["speed", "finite"],
    ),
    (
        "binary negative speed",
        dict(content=FRAME.tobytes(), headers={"Content-Type": RAW}, params={"speed": "-2", "command": 3}),
        422,
        ["speed", ">= 0"],
    ),
    (
        "binary absurd speed",
        dict(content=FRAME.tobytes(), headers={"Content-Type": RAW}, params={"speed": "1e300", "command": 3}),
        422,
        ["speed", "at most 100"],
    ),
    (
        "binary bad command",
        dict(content=FRAME.tobytes(), headers={"Content-Type": RAW}, params={"speed": "2", "command": "up"}),
        422,
        ["unknown command", "up"],
    ),
    (
        "binary short frame",
        dict(
            content=FRAME.tobytes()[:-7], headers={"Content-Type": RAW}, params={"speed": "2", "command": 3}
        ),
        422,
        ["body", "52793"],
    ),
    (
        "binary PNG as raw",
        dict(content=png_bytes(FRAME), headers={"Content-Type": RAW}, params={"speed": "2", "command": 3}),
        422,
        ["looks like a PNG"],
    ),
]
BATCH_CASES = [
    ("empty batch", dict(json={"frames": []}), 422, ["frames", "at least 1"]),
    ("too many frames", dict(json={"frames": [GOOD] * 65}), 422, ["65 frames", "at most 64"]),
    ("bad frame in batch", dict(json={"frames": [GOOD, _with(speed=-3)]}), 422, ["frames.1.speed"]),
    ("bad image in batch", dict(json={"frames": [GOOD, GOOD, _with(image="%%")]}), 422, ["frames.2.image"]),
    ("batch wrong type", dict(content=b"x", headers={"Content-Type": "text/csv"}), 415, ["Content-Type"]),
]
OIP_CASES = [
    ("OIP wrong datatype", dict(json=_oip(i0={"datatype": "FP32"})), 422, ["inputs.0", "UINT8"]),
    ("OIP wrong shape", dict(json=_oip(i0={"shape": [1, 200, 88, 3]})), 422, ["image", "[1, 88, 200, 3]"]),
    ("OIP data count", dict(json=_oip(i1={"shape": [2, 1]})), 422, ["inputs.1", "needs 2"]),
    ("OIP bad command", dict(json=_oip(i2={"data": [9]})), 422, ["CIL command code 9"]),
    (
        "OIP NaN speed",
        dict(
            content=json.dumps(_oip(i1={"data": [float("nan")]})),
            headers={"Content-Type": "application/json"},
        ),
        422,
        ["speed", "finite"],
    ),
    ("OIP negative speed", dict(json=_oip(i1={"data": [-1.0]})), 422, ["speed", ">= 0"]),
    (
        "OIP absurd speed",
        dict(json=_oip(i1={"data": [1e300], "datatype": "FP64"})),
        422,
        ["speed", "at most 100"],
    ),
    ("OIP parameters not an object", dict(json=_oip(i1={"parameters": [1]})), 200, []),
    ("OIP missing input", dict(json={"inputs": _oip()["inputs"][:2]}), 422, ["missing", "command"]),
    ("OIP unknown input", dict(json={"inputs": [*_oip()["inputs"], {"name": "lidar"}]}), 422, ["lidar"]),
    ("OIP unknown output", dict(json={**_oip(), "outputs": [{"name": "torque"}]}), 422, ["torque"]),
    ("OIP pixel out of range", dict(json=_oip(i0={"data": [300] * 52800})), 422, ["UINT8", "255"]),
    (
        "OIP binary size lies",
        dict(
            content=b'{"inputs":[{"name":"image","datatype":"UINT8","shape":[1,88,200,3],'
            b'"parameters":{"binary_data_size":52800}}]}' + b"\0" * 10,
            headers={"Inference-Header-Content-Length": "100", "Content-Type": "application/octet-stream"},
        ),
        422,
        ["inference header"],
    ),
    (
        "OIP short binary",
        dict(
            content=(
                h := json.dumps(
                    {
                        "inputs": [
                            {
                                "name": "image",
                                "datatype": "UINT8",
                                "shape": [1, 88, 200, 3],
                                "parameters": {"binary_data_size": 52800},
                            }
                        ]
                    }
                ).encode()
            )
            + b"\0" * 10,
            headers={
                "Inference-Header-Content-Length": str(len(h)),
                "Content-Type": "application/octet-stream",
            },
        ),
        422,
        ["binary data ends"],
    ),
    (
        "OIP header length not a number",
        dict(
            content=b"{}",
            headers={"Inference-Header-Content-Length": "x", "Content-Type": "application/octet-stream"},
        ),
        422,
        ["Inference-Header-Content-Length"],
    ),
    (
        "OIP gzip",
        dict(content=b"\x1f\x8b", headers={"Content-Encoding": "gzip", "Content-Type": "application/json"}),
        415,
        ["gzip"],
    ),
    (
        "OIP text/plain (a CORS-simple type)",
        dict(content=b"{}", headers={"Content-Type": "text/plain"}),
        415,
        ["Content-Type"],
    ),
    # no type and no Origin (the standard KServe / Triton clients): read as JSON, whose errors are 422
    ("OIP no content type", dict(content=b"{}"), 422, ["inputs"]),
    (
        "OIP no content type, cross-origin (a CORS-simple request)",
        dict(content=b"{}", headers={"Origin": "http://elsewhere.example"}),
        415,
        ["Content-Type", "Origin"],
    ),
]


def _check(r: httpx.Response, status: int, words: list[str]) -> None:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/json")
    if status == 200:
        return
    err = r.json()["error"]
    for w in words:
        assert w.lower() in err.lower(), f"{w!r} not in {err!r}"


@pytest.mark.parametrize("case,kw,status,words", CASES, ids=[c[0] for c in CASES])
def test_bad_act_input(client, case, kw, status, words):
    _check(client.post("/act", **kw), status, words)


@pytest.mark.parametrize("case,kw,status,words", BATCH_CASES, ids=[c[0] for c in BATCH_CASES])
def test_bad_batch_input(client, case, kw, status, words):
    _check(client.post("/act/batch", **kw), status, words)


@pytest.mark.parametrize("case,kw,status,words", OIP_CASES, ids=[c[0] for c in OIP_CASES])
def test_bad_oip_input(client, case, kw, status, words):
    _check(client.post("/v2/models/sncm/infer", **kw), status, words)


def test_routes_models_and_methods(client):
    _check(client.get("/nowhere"), 404, ["no route", "/nowhere"])
    _check(client.get("/act"), 405, ["method not allowed"])
    _check(client.get("/v2/models/resnet"), 404, ["resnet", "sncm"])
    _check(client.post("/v2/models/sncm/versions/9/infer", json=_oip()), 404, ["version '9'"])


def test_oversized_bodies_get_413(client, server):
    limit = server.app.state.settings.max_body_bytes
    _check(  # /act holds one frame: its own, smaller limit
        client.post("/act", content=b"x" * (ACT_BODY_LIMIT + 1), headers={"Content-Type": RAW}),
        413,
        ["/act limit", str(ACT_BODY_LIMIT)],
    )
    _check(
        client.post("/act/batch", content=b"x" * (limit + 1), headers={"Content-Type": "application/json"}),
        413,
        ["SNCM_MAX_BODY_BYTES", str(limit)],
    )

    def chunks():  # no Content-Length: the limit is enforced as the body streams in
        for _ in range(limit // 65536 + 2):
            yield b"\0" * 65536

    _check(
        client.post("/act/batch", content=chunks(), headers={"Content-Type": "application/json"}),
        413,
        ["limit"],
    )


def test_declared_huge_body_is_refused_without_reading_it(server):
    host, port = server.url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=10) as s:
        s.sendall(
            b"POST /act HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/octet-stream\r\n"
            b"Content-Length: 10000000000\r\n\r\n" + b"\0" * 1000
        )
        reply = s.recv(65536).decode(errors="replace")
    assert reply.startswith("HTTP/1.1 413") and "over the /act limit" in reply


def test_admin_tokens(client):
    for path in ("/admin/reload", "/monitor/reset"):
        r = client.post(path)
        _check(r, 401, ["Authorization"])
        assert r.headers["WWW-Authenticate"].startswith("Bearer")
        _check(client.post(path, headers={"Authorization": "Basic abc"}), 401, ["Bearer"])
        r = client.post(path, headers={"Authorization": "Bearer wrong"})
        _check(r, 401, ["wrong bearer token"])
        assert 'error="invalid_token"' in r.headers["WWW-Authenticate"]
    ok = client.post("/monitor/reset", headers={"Authorization": f"Bearer {ADMIN_TOKEN}"})
    assert ok.status_code == 200 and ok.json()["window"] == 200
    outside = client.post(  # outside the bundle root: refused without saying whether it exists
        "/admin/reload", headers={"Authorization": f"Bearer {ADMIN_TOKEN}"}, json={"bundle": "/etc"}
    )
    _check(outside, 403, ["inside the bundle root"])
    missing = Path(tempfile.gettempdir()) / "no-such-bundle-here"
    bad = client.post(
        "/admin/reload", headers={"Authorization": f"Bearer {ADMIN_TOKEN}"}, json={"bundle": str(missing)}
    )
    _check(bad, 409, ["still serving tiny", "manifest.json not found"])
    assert str(missing.parent) not in bad.json()["error"]  # no host paths in error bodies
    _check(
        client.post("/admin/reload", headers={"Authorization": f"Bearer {ADMIN_TOKEN}"}, json={"path": "x"}),
        422,
        ["path"],
    )


def test_admin_disabled_without_a_token(tiny_bundle):
    with serve(settings_for(tiny_bundle, admin_token=None)) as s, httpx.Client(base_url=s.url) as c:
        _check(
            c.post("/admin/reload", headers={"Authorization": "Bearer anything"}),
            403,
            ["disabled", "SNCM_ADMIN_TOKEN"],
        )
        _check(c.post("/monitor/reset"), 403, ["disabled"])


def test_server_still_serves_after_every_bad_input(client):
    r = client.post("/act", json=GOOD)
    assert r.status_code == 200 and -1 <= r.json()["steer"] <= 1
    metrics = client.get("/metrics").text
    assert 'sncm_http_requests_total{code="500"' not in metrics
    assert 'outcome="error"' not in metrics
