"""The API against its own OpenAPI spec (schemathesis), the v2 protocol's probes, offline /docs."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest

from .conftest import ADMIN_TOKEN, serve, settings_for

CHECKS = "not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance"


def _st() -> str:
    exe = Path(sys.executable).with_name("st")
    return str(exe) if exe.exists() else (shutil.which("st") or "st")


def test_schemathesis_finds_nothing_over_the_whole_spec(server, tmp_path):
    """Every operation, every phase (examples, coverage, fuzzing, stateful): 0 failures."""
    config = tmp_path / "schemathesis.toml"
    config.write_text('[parameters]\n"path.model_name" = "sncm"\n')  # so infer and model routes are reached
    proc = subprocess.run(
        [
            _st(),
            "--config-file",
            str(config),
            "--no-color",
            "run",
            server.url + "/openapi.json",
            "--checks",
            CHECKS,
            "--max-examples",
            "25",
            "--seed",
            "1",
            "-H",
            f"Authorization: Bearer {ADMIN_TOKEN}",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    assert "passed" in out and "failure" not in out.split("SUMMARY")[-1].lower(), out[-2000:]
    assert httpx.get(server.url + "/v2/health/ready").status_code == 200  # and it still serves


def test_every_response_content_type_is_in_the_spec(client):
    spec = client.get("/openapi.json").json()
    metrics = spec["paths"]["/metrics"]["get"]["responses"]["200"]["content"]
    assert list(metrics) == ["text/plain"]
    assert client.get("/metrics").headers["content-type"].startswith("text/plain")
    batch = spec["paths"]["/act/batch"]["post"]["requestBody"]["content"]["application/json"]["schema"]
    assert "$ref" not in str(batch)  # the frames' schema is inlined: it resolves inside the document


def test_docs_work_offline(client):
    html = client.get("/docs").text
    assert "/docs-static/swagger-ui-bundle.js" in html and "cdn" not in html.lower()
    js = client.get("/docs-static/swagger-ui-bundle.js")
    assert js.status_code == 200 and len(js.content) > 100_000


def test_model_probes_and_versions(client):
    version = client.get("/v2/models/sncm").json()["versions"][0]
    assert client.get(f"/v2/models/sncm/versions/{version}").json()["name"] == "sncm"
    assert client.get("/v2/models/sncm/versions/nope").status_code == 404
    assert client.get("/v2/models/sncm/ready").json() == {"name": "sncm", "ready": True}
    assert client.get(f"/v2/models/sncm/versions/{version}/ready").json()["ready"] is True
    assert client.get("/v2/models/other/ready").status_code == 404


def test_model_ready_is_false_with_400_before_a_bundle(tiny_bundle):
    with serve(settings_for(None), wait_ready=False) as s, httpx.Client(base_url=s.url) as c:
        r = c.get("/v2/models/sncm/ready")
        assert r.status_code == 400 and r.json()["ready"] is False and r.json()["name"] == "sncm"
        r = c.get("/v2/health/ready")
        assert r.status_code == 400 and r.json()["ready"] is False


def test_oip_without_outputs_returns_every_output(client):
    frame = np.zeros((1, 88, 200, 3), np.uint8)
    body = {
        "inputs": [
            {"name": "image", "datatype": "UINT8", "shape": [1, 88, 200, 3], "data": frame.ravel().tolist()},
            {"name": "speed", "datatype": "FP32", "shape": [1, 1], "data": [2.0]},
            {"name": "command", "datatype": "INT32", "shape": [1], "data": [3]},
        ]
    }
    r = client.post("/v2/models/sncm/infer", json=body)
    assert r.status_code == 200, r.text
    assert [o["name"] for o in r.json()["outputs"]] == ["action", "consistency"]


@pytest.mark.parametrize("ctype", ["text/plain", "application/x-www-form-urlencoded", "multipart/form-data"])
def test_cors_simple_content_types_never_reach_the_model(client, ctype):
    """A page in a browser can POST these cross-site without a preflight: none may act or feed the monitor."""
    before = client.get("/metrics").text.count('outcome="ok"')
    for path in ("/act", "/act/batch", "/v2/models/sncm/infer"):
        r = client.post(
            path, content=b'{"image": "", "speed": 1, "command": 3}', headers={"Content-Type": ctype}
        )
        assert r.status_code == 415, (path, r.text)
    assert client.get("/metrics").text.count('outcome="ok"') == before
    assert "access-control-allow-origin" not in {k.lower() for k in client.get("/monitor").headers}


def test_large_json_infer_bodies_are_parsed_in_a_worker_process_with_the_same_errors(client, server):
    frame = np.zeros((1, 88, 200, 3), np.uint8).ravel().tolist()
    bad = {
        "inputs": [
            {"name": "image", "datatype": "UINT8", "shape": [1, 88, 200, 4], "data": frame},
            {"name": "speed", "datatype": "FP32", "shape": [1, 1], "data": [2.0]},
            {"name": "command", "datatype": "INT32", "shape": [1], "data": [3]},
        ]
    }
    r = client.post("/v2/models/sncm/infer", json=bad)  # ~150 KB: over the in-thread size
    assert r.status_code == 422 and "inputs.0 (image)" in r.json()["error"]
    assert server.plane._json_pool is not None  # it went through the worker process
    bad["inputs"][0]["shape"] = [1, 88, 200, 3]
    ok = client.post("/v2/models/sncm/infer", json=bad)
    assert ok.status_code == 200 and [o["name"] for o in ok.json()["outputs"]] == ["action", "consistency"]
