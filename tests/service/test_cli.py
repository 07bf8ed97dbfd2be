"""Settings (SNCM_ env prefix), the ``sncm-serve`` flags that mirror them, the CLI run for real, no torch."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import httpx
import pytest
from pydantic import ValidationError

from sncm.service.cli import build_parser, main, settings_from_args
from sncm.service.settings import Settings


def test_every_setting_is_documented_and_has_a_flag():
    helptext = build_parser().format_help()
    for name, field in Settings.model_fields.items():
        assert field.description, f"{name} has no description"
        assert "--" + name.replace("_", "-") in helptext
        assert f"SNCM_{name.upper()}" in helptext


def test_env_then_flags(monkeypatch, tmp_path):
    monkeypatch.setenv("SNCM_PORT", "9123")
    monkeypatch.setenv("SNCM_MAX_WAIT_MS", "4.5")
    monkeypatch.setenv("SNCM_ADMIN_TOKEN", "s3cret-0123456789abcdef")
    s = settings_from_args(["--bundle", str(tmp_path), "--max-batch-size", "8", "--int8"])
    assert (s.port, s.max_wait_ms, s.max_batch_size, s.int8) == (9123, 4.5, 8, "true")
    assert settings_from_args(["--int8", "auto"]).int8 == "auto"
    assert Settings(int8=False).int8_option() is False and Settings(int8="on").int8_option() is True
    assert s.admin_token_value() == "s3cret-0123456789abcdef" and "s3cret-0123456789abcdef" not in repr(s)
    assert settings_from_args(["--port", "7000"]).port == 7000  # a flag beats the environment


def test_bad_settings_are_named():
    with pytest.raises(ValidationError, match="max_batch_size"):
        Settings(max_batch_size=0)
    with pytest.raises(ValidationError, match="max_request_frames"):
        Settings(max_request_frames=100, queue_size=10)
    assert Settings(admin_token="").admin_token_value() is None


def test_a_renamed_setting_is_refused_not_ignored(monkeypatch):
    assert settings_from_args(["--threads", "3"]).threads == 3
    monkeypatch.setenv("SNCM_INTRA_OP_THREADS", "2")
    with pytest.raises(ValidationError, match="SNCM_THREADS"):
        Settings()


def test_main_fails_fast_on_a_directory_that_is_not_a_bundle(tmp_path, capsys):
    assert main(["--bundle", str(tmp_path)]) == 2
    assert "manifest.json not found" in capsys.readouterr().err
    assert main(["--port", "99999"]) == 2
    assert "--port" in capsys.readouterr().err


def _start_serve(bundle, *args) -> tuple[subprocess.Popen, str]:
    """``sncm-serve`` as a user runs it, on a free loopback port, once ready."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if not k.startswith("SNCM_")}
    env.update(SNCM_BUNDLE=str(bundle), SNCM_LOG_LEVEL="warning", OMP_NUM_THREADS="1")
    serve = os.path.join(os.path.dirname(sys.executable), "sncm-serve")
    proc = subprocess.Popen(
        [serve, "--port", str(port), *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while True:
        try:
            if httpx.get(url + "/v2/health/ready").status_code == 200:
                return proc, url
        except httpx.TransportError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(proc.stdout.read() if proc.poll() is not None else "timeout")
        time.sleep(0.1)


def test_sncm_serve_runs_for_real(tiny_bundle):
    proc, url = _start_serve(tiny_bundle, "--max-batch-size", "4")
    try:
        meta = httpx.get(url + "/v2/models/sncm").json()
        assert meta["versions"] == ["tiny"]
    finally:
        proc.terminate()
        proc.wait(10)


def _children(pid: int) -> set[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return {int(x) for x in out.split()}


def _alive(pids: set[int]) -> set[int]:
    out = subprocess.run(
        ["ps", "-o", "pid=,stat=", "-p", ",".join(map(str, pids))], capture_output=True, text=True
    )
    return {int(line.split()[0]) for line in out.stdout.splitlines() if line.split()[1:2] != ["Z"]}


@pytest.mark.parametrize("stop", ["terminate", "kill"])
def test_no_child_process_outlives_the_server(tiny_bundle, stop):
    """The OIP JSON parser's spawned worker (and multiprocessing's resource tracker) end with the
    server: joined on a clean stop, and gone by themselves when the server is killed."""
    proc, url = _start_serve(tiny_bundle)
    try:
        image = {"name": "image", "datatype": "UINT8", "shape": [1, 88, 200, 3], "data": [0] * 52800}
        body = {
            "inputs": [
                image,
                {"name": "speed", "datatype": "FP32", "shape": [1, 1], "data": [1.0]},
                {"name": "command", "datatype": "INT32", "shape": [1], "data": [3]},
            ]
        }
        assert httpx.post(url + "/v2/models/sncm/infer", json=body, timeout=30).status_code == 200
        children = _children(proc.pid)
        assert children, "a JSON body over 16 KiB is parsed in a worker process"
    finally:
        getattr(proc, stop)()
        proc.wait(20)
    deadline = time.monotonic() + 10
    while _alive(children) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(children), f"outlived the server ({stop}): {_alive(children)}"


def test_the_serving_path_never_imports_torch_training_or_export():
    code = (
        "import sys\n"
        "import sncm.service, sncm.service.app, sncm.service.cli, sncm.service.routes\n"
        "app = sncm.service.create_app()\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'torch' or m.startswith(('sncm.training', 'sncm.export')))\n"
        "print(bad)\n"
        "sys.exit(1 if bad else 0)\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("SNCM_")}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
