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


def test_main_fails_fast_on_a_directory_that_is_not_a_bundle(tmp_path, capsys):
    assert main(["--bundle", str(tmp_path)]) == 2
    assert "manifest.json not found" in capsys.readouterr().err
    assert main(["--port", "99999"]) == 2
    assert "--port" in capsys.readouterr().err


def test_sncm_serve_runs_for_real(tiny_bundle):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if not k.startswith("SNCM_")}
    env.update(SNCM_BUNDLE=str(tiny_bundle), SNCM_LOG_LEVEL="warning", OMP_NUM_THREADS="1")
    serve = os.path.join(os.path.dirname(sys.executable), "sncm-serve")
    proc = subprocess.Popen(
        [serve, "--port", str(port), "--max-batch-size", "4"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/v2/health/ready").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert proc.poll() is None and time.monotonic() < deadline, (
                proc.stdout.read() if proc.poll() else "timeout"
            )
            time.sleep(0.1)
        meta = httpx.get(f"http://127.0.0.1:{port}/v2/models/sncm").json()
        assert meta["versions"] == ["tiny"]
    finally:
        proc.terminate()
        proc.wait(10)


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
