"""Fixtures for the service tests: a real uvicorn server on a loopback port, over the real tiny bundle.

``serve(settings)`` starts ``create_app`` under uvicorn in a thread on a socket bound to
127.0.0.1:0 (so the port is free by construction) and yields a ``Served`` with its base URL, app
and registry; it waits until the OIP readiness probe says ready.
"""

from __future__ import annotations

import base64
import contextlib
import io
import socket
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest
import uvicorn
from prometheus_client import CollectorRegistry

from sncm.service import Settings, create_app
from sncm.service.cli import uvicorn_options

ADMIN_TOKEN = "test-token-5b1c-0123456789"


@dataclass
class Served:
    url: str
    app: object
    registry: CollectorRegistry
    server: uvicorn.Server

    @property
    def plane(self):
        return self.app.state.plane


@contextlib.contextmanager
def serve(settings: Settings, policy=None, wait_ready: bool = True):
    """Run the app under uvicorn on a free loopback port until the block ends."""
    registry = CollectorRegistry()
    app = create_app(settings, policy, registry)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    config = uvicorn.Config(app, **{**uvicorn_options(settings), "log_level": "warning", "access_log": False})
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    try:
        while not server.started:
            if time.monotonic() > deadline or not thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.01)
        if wait_ready:
            while httpx.get(url + "/v2/health/ready").status_code != 200:
                if time.monotonic() > deadline:
                    raise RuntimeError("the server never became ready")
                time.sleep(0.02)
        yield Served(url, app, registry, server)
    finally:
        server.should_exit = True
        thread.join(10)
        sock.close()


def settings_for(bundle, **kw) -> Settings:
    base = dict(
        bundle=bundle,
        threads=1,
        inter_op_threads=1,
        admin_token=ADMIN_TOKEN,
        max_wait_ms=1.0,
        backend="onnxruntime",  # the exact reference: DirectBundle runs onnxruntime too
        bundle_root=Path(tempfile.gettempdir()),  # every test's bundles live under pytest's temp folders
    )
    base.update(kw)
    return Settings(**base)


@pytest.fixture(scope="session")
def server(tiny_bundle):
    """One shared server over ``tiny_bundle`` for tests that do not need their own settings."""
    with serve(settings_for(tiny_bundle)) as s:
        yield s


@pytest.fixture()
def client(server):
    with httpx.Client(base_url=server.url, timeout=30) as c:
        yield c


def png_bytes(frame: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="PNG")
    return buf.getvalue()


def jpeg_bytes(frame: np.ndarray, quality: int = 90) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


class DirectBundle:
    """The parity reference: the bundle runner's graphs called one sample at a time, without any
    service code (no parsing, batching or grouping by command)."""

    def __init__(self, bundle_dir) -> None:
        from sncm.runtime import BundleRunner

        self._runner = BundleRunner.load(bundle_dir)

    def act(self, images: np.ndarray, speeds, commands) -> np.ndarray:
        feats = self._runner.features(images, np.asarray(speeds, dtype=np.float32))
        return np.stack([self._runner.branch(int(c), feats[i : i + 1])[0] for i, c in enumerate(commands)])


@pytest.fixture(scope="session")
def direct(tiny_bundle):
    return DirectBundle(tiny_bundle)


def road_frames(steers, seed=0) -> np.ndarray:
    from sncm.training.synthetic import render_road

    rng = np.random.default_rng(seed)
    return np.stack([render_road(float(s), rng) for s in steers])


def val_frames(val_dir):
    """(rgb, speeds m/s, branch indices) of a CIL folder, as the model's own validation traffic.

    Read the way ``sncm-export`` reads its validation frames (every frame of the tiny folder).
    """
    from sncm.export.frames import read_validation_frames

    val = read_validation_frames(val_dir)
    return val.images, val.speeds.reshape(-1), val.commands


def copy_bundle(src, dst, *, version=None):
    """A copy of a real bundle, optionally relabelled (``version``) so a reload to it is visible."""
    import json
    import shutil

    from sncm.manifest import MANIFEST_FILE

    shutil.copytree(src, dst)
    doc = json.loads((dst / MANIFEST_FILE).read_text())
    if version is not None:
        doc["model_version"] = version
    (dst / MANIFEST_FILE).write_text(json.dumps(doc, indent=2))
    return dst


def post_all(url, bodies, workers=8, path="/act"):
    """POST every JSON body with ``workers`` concurrent keep-alive clients; responses in input order."""
    from concurrent.futures import ThreadPoolExecutor

    local = threading.local()

    def one(body):
        if not hasattr(local, "c"):
            local.c = httpx.Client(base_url=url, timeout=30)
        return local.c.post(path, json=body)

    with ThreadPoolExecutor(workers) as pool:
        return list(pool.map(one, bodies))
