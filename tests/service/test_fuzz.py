"""Property-based fuzzing of every parse path: random bytes, random JSON, mutated valid requests.

Each parser either returns what it promises or raises an ``SNCMError`` with a 4xx status; nothing
else escapes, and none takes long. The last test sends such inputs to a real server on loopback:
never a 5xx, and the server keeps serving.
"""

from __future__ import annotations

import base64
import json
import time

import httpx
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from prometheus_client import CollectorRegistry

from sncm.commands import Command, parse_command
from sncm.errors import SNCMError
from sncm.frame import FRAME_NBYTES, validate_speed
from sncm.service import oip
from sncm.service.dataplane import DataPlane
from sncm.service.decode import decode_base64, decode_frame
from sncm.service.schemas import json_body
from sncm.service.settings import Settings

from .conftest import png_bytes

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner, max_size=5),
    max_leaves=30,
)
FRAME = np.zeros((88, 200, 3), np.uint8)
PNG = png_bytes(FRAME)


def _refused_cleanly(fn, *args) -> None:
    t0 = time.perf_counter()
    try:
        fn(*args)
    except SNCMError as exc:
        assert 400 <= exc.status_code < 500, exc
        assert len(str(exc)) < 2000  # an echo of the input is cut short
    assert time.perf_counter() - t0 < 1.0


@FUZZ
@given(st.one_of(st.text(max_size=50), st.integers(), st.floats(), st.booleans(), JSON))
def test_parse_command(value):
    try:
        assert isinstance(parse_command(value), Command)
    except SNCMError as exc:
        assert exc.status_code == 422


@FUZZ
@given(st.text(alphabet=st.characters(), max_size=30))
def test_parse_command_digits_of_any_script(value):
    _refused_cleanly(parse_command, value)
    _refused_cleanly(parse_command, "9" * 5000)


@FUZZ
@given(st.one_of(JSON, st.integers(min_value=-(10**400), max_value=10**400)))
def test_validate_speed(value):
    _refused_cleanly(validate_speed, value)


@FUZZ
@given(st.binary(max_size=4096), st.sampled_from(["png", "jpeg", "raw", None]))
def test_decode_frame_random_bytes(data, fmt):
    _refused_cleanly(decode_frame, data, fmt)


@FUZZ
@given(st.integers(0, len(PNG) - 1), st.binary(min_size=1, max_size=64))
def test_decode_frame_mutated_png(at, patch):
    data = PNG[:at] + patch + PNG[at + len(patch) :]
    _refused_cleanly(decode_frame, data, "png")


def test_oversized_encoded_frames_are_refused_before_decoding():
    big = PNG + b"\0" * (2 * FRAME_NBYTES)
    t0 = time.perf_counter()
    _refused_cleanly(decode_frame, big, "png")
    _refused_cleanly(decode_base64, base64.b64encode(big).decode())
    assert time.perf_counter() - t0 < 0.05


@FUZZ
@given(st.text(max_size=200))
def test_decode_base64(text):
    _refused_cleanly(decode_base64, text)


@FUZZ
@given(st.binary(max_size=512))
def test_json_body(data):
    _refused_cleanly(json_body, data)


def _oip_valid() -> dict:
    return {
        "inputs": [
            {"name": "image", "datatype": "UINT8", "shape": [1, 88, 200, 3], "data": FRAME.ravel().tolist()},
            {"name": "speed", "datatype": "FP32", "shape": [1, 1], "data": [2.0]},
            {"name": "command", "datatype": "INT32", "shape": [1], "data": [3]},
        ]
    }


@FUZZ
@given(JSON)
def test_oip_random_json(doc):
    _refused_cleanly(oip.parse_infer, json.dumps(doc).encode(), None, 64)


@FUZZ
@given(st.integers(0, 2), st.sampled_from(["name", "datatype", "shape", "data", "parameters"]), JSON)
def test_oip_mutated_valid_request(i, key, value):
    doc = _oip_valid()
    doc["inputs"][i][key] = value
    _refused_cleanly(oip.parse_infer, json.dumps(doc).encode(), None, 64)


@FUZZ
@given(st.lists(st.integers(-(2**62), 2**62), min_size=0, max_size=12))
def test_oip_huge_or_many_dimensions(shape):
    doc = _oip_valid()
    doc["inputs"][0]["shape"] = shape
    doc["inputs"][0]["data"] = [0]
    _refused_cleanly(oip.parse_infer, json.dumps(doc).encode(), None, 64)


@FUZZ
@given(st.binary(max_size=256), st.one_of(st.none(), st.text(max_size=12)))
def test_oip_binary_random(data, header_length):
    _refused_cleanly(oip.parse_infer, data, header_length, 64)


@FUZZ
@given(JSON, st.one_of(JSON, st.text(max_size=10)), st.one_of(JSON, st.text(max_size=10)))
def test_dataplane_parsers(obj, speed, command):
    plane = _plane()
    _refused_cleanly(plane.parse_act, obj)
    _refused_cleanly(plane.parse_act_batch, obj)
    _refused_cleanly(plane.parse_act_batch, {"frames": [obj]})
    _refused_cleanly(plane.parse_binary, FRAME.tobytes(), "raw", speed, command, None)
    _refused_cleanly(
        plane.parse_act, {"image": base64.b64encode(PNG).decode(), "speed": speed, "command": command}
    )


_PLANE: list[DataPlane] = []


def _plane() -> DataPlane:
    if not _PLANE:
        _PLANE.append(DataPlane(Settings(), CollectorRegistry()))
    return _PLANE[0]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    path=st.sampled_from(["/act", "/act/batch", "/v2/models/sncm/infer"]),
    ctype=st.sampled_from(["application/json", "application/octet-stream", "image/png", "image/jpeg"]),
    body=st.one_of(st.binary(max_size=2048), JSON.map(lambda d: json.dumps(d).encode())),
    params=st.dictionaries(
        st.sampled_from(["speed", "command", "agent_id"]), st.text(max_size=20), max_size=3
    ),
)
def test_live_server_never_answers_5xx(server, path, ctype, body, params):
    r = httpx.post(
        server.url + path, content=body, params=params, headers={"Content-Type": ctype}, timeout=10
    )
    assert r.status_code < 500, (path, ctype, body[:80], r.text)
    assert r.headers["content-type"].startswith("application/json")
