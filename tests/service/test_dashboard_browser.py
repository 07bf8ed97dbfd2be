"""The dashboard in a real browser: headless Chromium (Debian's ``chromium``, which ``make test``
installs when missing) loads /dashboard of a live server with live traffic; every panel must render
with the served data and the page must log no console error.
"""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from .conftest import b64, serve, settings_for, val_frames

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (make test installs Debian's chromium)"
)


def _chromium(url: str, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [
            CHROMIUM,
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--no-first-run",
            "--enable-logging=stderr",
            "--v=0",
            "--virtual-time-budget=4000",
            "--window-size=1400,1300",
            *extra,
            url,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_every_panel_renders_live_data_without_console_errors(tiny_bundle, tiny_val_dir, tmp_path):
    rgb, speeds, commands = val_frames(tiny_val_dir)
    with serve(settings_for(tiny_bundle)) as s:
        import httpx

        with httpx.Client(base_url=s.url) as c:
            for i in range(len(rgb)):
                body = {
                    "image": b64(rgb[i].tobytes()),
                    "speed": float(speeds[i]),
                    "command": int(commands[i]) + 2,
                }
                assert c.post("/act", json=body).status_code == 200
            version = c.get("/v2/models/sncm").json()["versions"][0]
            samples = {k: v["samples"] for k, v in c.get("/monitor").json()["commands"].items()}
        dom = _chromium(s.url + "/dashboard", "--dump-dom")
        shot = tmp_path / "dashboard.png"
        pic = _chromium(s.url + "/dashboard", f"--screenshot={shot}")
    assert dom.returncode == 0, dom.stderr[-2000:]
    html = dom.stdout
    assert version in html  # the model line was filled in from /monitor
    assert "not serving" not in html
    for name, n in samples.items():
        panel = re.search(rf'id="cmd-{name}".*?class="meta">([^<]*)<', html, re.S)
        assert panel, f"no panel for {name}"
        assert f"frames {n}/" in panel.group(1), (name, panel.group(1))  # the frame window, from /monitor
        assert re.match(r"passages \d+/\d+: unlike the demonstrations \d+", panel.group(1)), panel.group(1)
    assert html.count("<canvas") >= 2 + 2 * len(samples)  # traffic charts + histogram and D_B per command
    console = [line for line in dom.stderr.splitlines() + pic.stderr.splitlines() if "CONSOLE" in line]
    errors = [line for line in console if re.search(r"error|uncaught", line, re.I)]
    assert not errors, errors
    assert pic.returncode == 0 and shot.exists() and shot.stat().st_size > 10_000
    assert np.frombuffer(shot.read_bytes()[:8], np.uint8).tolist() == [137, 80, 78, 71, 13, 10, 26, 10]
