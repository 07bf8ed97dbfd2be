"""Fixtures for tests/docker: the serve image's install step in a fresh venv, and a server started from it.

No Docker engine runs here, so the image is checked through its parts: ``serve_venv`` builds the
image's build context from the Dockerfile's own COPY lines and runs the Dockerfile's install script
(docker/install-serve.sh) on it; ``served`` starts that venv's ``sncm-serve`` configured only by the
Dockerfile's SNCM_* environment (host and port moved to loopback, the bundle path to ``tiny_bundle``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # --import-mode=importlib: make dockertest importable

from dockertest import (  # noqa: E402
    ADMIN_TOKEN,
    DOCKER,
    START_TIMEOUT_S,
    Served,
    ServeVenv,
    build_context,
    dockerfile_env,
    free_port,
    http,
    raw_frame,
)

from sncm.commands import COMMAND_NAMES  # noqa: E402


@pytest.fixture(scope="session")
def serve_venv(tmp_path_factory, request) -> ServeVenv:
    """A fresh venv holding what docker/Dockerfile's build stage installs, by the same script; built
    once per run and shared by the xdist workers (``_built_once``: the docker modules landing on both
    workers built it twice, ~90 s of CPU each on the AVX2 EPYC). Read-only for the tests.

    The install (pip, mostly waiting on one core) runs while ``tiny_bundle`` trains and exports on the
    other, so the two slow set-ups of this folder overlap.
    """
    from tests.conftest import _built_once

    def build(root: Path) -> dict:
        ctx = build_context(DOCKER / "Dockerfile", "build", root / "ctx")
        script = root / "ctx" / "usr/local/bin/install-serve.sh"
        assert script.is_file(), "the Dockerfile's build stage must copy docker/install-serve.sh"
        env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
        # a fresh venv from the system interpreter, as python:3.11-slim's python3 would make it
        env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".venv" not in p)
        log_path = root / "install.log"
        t0 = time.perf_counter()
        with log_path.open("w") as log_file:
            proc = subprocess.Popen(
                ["sh", str(script), str(root / "venv"), str(ctx)],
                env=env,
                cwd=root,
                stdout=log_file,
                stderr=subprocess.STDOUT,
            )
            try:
                request.getfixturevalue("tiny_bundle")
                returncode = proc.wait(timeout=600)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
        elapsed = time.perf_counter() - t0
        assert returncode == 0, f"install-serve.sh failed ({returncode}):\n{log_path.read_text()[-4000:]}"
        (root / "elapsed.txt").write_text(f"{elapsed:.3f}")
        print(f"\ninstall-serve.sh: fresh venv with .[serve] in {elapsed:.1f} s (beside tiny_bundle)")
        return {"venv": root / "venv", "log": log_path, "elapsed": root / "elapsed.txt"}

    made = _built_once(tmp_path_factory, "serve_venv", build)
    return ServeVenv(made["venv"], float(made["elapsed"].read_text()), made["log"].read_text())


def _wait_ready(url: str, proc: subprocess.Popen, log: Path) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"sncm-serve exited with {proc.returncode}:\n{log.read_text()[-4000:]}")
        try:
            if http("GET", url + "/v2/health/ready", timeout=2)[0] == 200:
                return
        except OSError:
            pass
        time.sleep(0.2)
    raise AssertionError(f"sncm-serve not ready in {START_TIMEOUT_S} s:\n{log.read_text()[-4000:]}")


def _traffic(url: str, bundle: Path) -> None:
    """Requests that make every labelled metric exist: each command, a bad input, a reload."""
    for i, command in enumerate(COMMAND_NAMES):
        status, _, body = http(
            "POST", url + "/act", {"image": raw_frame(40 * i), "speed": 3.0, "command": command}
        )
        assert status == 200, body
    frames = [{"image": raw_frame(90), "speed": 1.0, "command": c} for c in COMMAND_NAMES]
    assert http("POST", url + "/act/batch", {"frames": frames})[0] == 200
    assert http("POST", url + "/act", {"image": "not base64!", "speed": 1.0, "command": "left"})[0] == 422
    status, _, body = http("POST", url + "/admin/reload", {"bundle": str(bundle)}, token=ADMIN_TOKEN)
    assert status == 200, body


@pytest.fixture(scope="session")
def served(serve_venv, tiny_bundle, tmp_path_factory):
    """``sncm-serve`` from the fresh venv, configured by the Dockerfile's ENV alone (no flags)."""
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith("SNCM_") and k not in ("VIRTUAL_ENV", "PYTHONPATH")
    }
    image_env = dockerfile_env(DOCKER / "Dockerfile", "runtime")
    port = free_port()
    sncm_env = {k: v for k, v in image_env.items() if k.startswith("SNCM_")}
    sncm_env.update(
        SNCM_BUNDLE=str(tiny_bundle),
        SNCM_HOST="127.0.0.1",
        SNCM_PORT=str(port),
        SNCM_GRPC_PORT=str(free_port()),
        SNCM_THREADS="1",
        SNCM_ADMIN_TOKEN=ADMIN_TOKEN,
    )
    env.update(sncm_env)
    env["OMP_NUM_THREADS"] = "1"
    log = tmp_path_factory.mktemp("served") / "sncm-serve.log"
    with log.open("w") as out:
        proc = subprocess.Popen(
            [str(serve_venv.serve)],
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            cwd=tmp_path_factory.getbasetemp(),
        )
    url = f"http://127.0.0.1:{port}"
    try:
        _wait_ready(url, proc, log)
        _traffic(url, tiny_bundle)
        metrics_text = http("GET", url + "/metrics")[2].decode()
        yield Served(url, port, sncm_env, metrics_text, proc)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
