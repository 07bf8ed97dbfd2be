"""The data plane without HTTP: OIP parsing, model/version checks and inference are transport-free
(another transport can reuse them), and the traffic statistics live beside the metrics."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest
from prometheus_client import CollectorRegistry

from sncm.runtime import BundleRunner
from sncm.service.dataplane import DataPlane
from sncm.service.errors import ModelNotFoundError, UnsupportedMediaTypeError
from sncm.service.metrics import TrafficStats
from sncm.service.settings import Settings

from .conftest import road_frames


@pytest.fixture(scope="module")
def plane(tiny_bundle):
    p = DataPlane(Settings(bundle=str(tiny_bundle)), CollectorRegistry(), BundleRunner.load(tiny_bundle))
    p.start()
    yield p
    p.stop()


def _oip_json(frames: np.ndarray, speeds, codes) -> bytes:
    return json.dumps(
        {
            "inputs": [
                {
                    "name": "image",
                    "datatype": "UINT8",
                    "shape": list(frames.shape),
                    "data": frames.reshape(-1).tolist(),
                },
                {"name": "speed", "datatype": "FP32", "shape": [len(speeds)], "data": list(speeds)},
                {"name": "command", "datatype": "INT32", "shape": [len(codes)], "data": list(codes)},
            ]
        }
    ).encode()


def test_oip_infer_without_a_transport(plane, direct):
    frames = road_frames([-0.3])  # the JSON form carries one frame
    body, headers = asyncio.run(plane.infer_oip(_oip_json(frames, [2.0], [3]), None, "sncm"))
    doc = json.loads(body)
    assert headers["Content-Type"] == "application/json" and doc["model_name"] == "sncm"
    action = np.array(next(o for o in doc["outputs"] if o["name"] == "action")["data"]).reshape(1, 3)
    assert np.allclose(action, direct.act(frames, [2.0], [1]), atol=1e-5)  # CIL code 3 -> branch 1
    with pytest.raises(ModelNotFoundError, match="unknown model"):
        asyncio.run(plane.infer_oip(b"{}", None, "other"))
    with pytest.raises(ModelNotFoundError, match="no version"):
        plane.served_version("sncm", "nope")
    with pytest.raises(UnsupportedMediaTypeError, match="gzip"):
        asyncio.run(plane.infer_oip(b"{}", None, "sncm", content_encoding="gzip"))


def test_traffic_stats_rate_percentiles_and_history():
    t = TrafficStats(latency_window=100, history_points=5, interval_s=0.0)
    for ms in (1, 2, 3, 4, 100):
        t.record(ms / 1000)
    v = t.view(queue_frames=2)
    assert v["requests_per_s"] > 0 and v["latency_ms_p50"] == pytest.approx(3.0) and v["latency_ms_p99"] > 90
    assert v["queue_frames"] == 2 and len(v["history"]) == 5
