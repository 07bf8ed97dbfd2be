"""clients/examples/drive_embedded.py, the example a user copies around their own simulator, drives
an episode through a real served bundle and reports the monitor's verdicts; the frames it sent
reached the monitor with their timestamps and route hints."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.service.conftest import serve, settings_for

EXAMPLE = Path(__file__).resolve().parents[2] / "clients" / "examples" / "drive_embedded.py"


@pytest.mark.slow
def test_the_example_client_drives_a_served_bundle(tiny_monitor_bundles):
    with serve(settings_for(tiny_monitor_bundles["healthy"])) as s:
        run = subprocess.run(
            [sys.executable, str(EXAMPLE), "--url", s.url, "--town", "curves01", "--max-seconds", "40"],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert run.returncode == 0, run.stderr[-3000:]
        out = json.loads(run.stdout)
        import httpx

        timing = httpx.get(s.url + "/monitor").json()["passages"]["timing"]
    assert out["frames"] > 50 and out["simulated_s"] > 0
    assert set(out["monitor"]) == {"follow_lane", "left", "right", "straight"}
    assert timing["timestamped"] == out["frames"] and timing["untimed"] == 0  # every frame timed
    assert timing["hinted"] == out["hinted_frames"]  # the route hint on every junction frame, only there
    assert out["hinted_frames"] > 0 or not out["junctions"]


def test_the_example_client_answers_help():
    run = subprocess.run([sys.executable, str(EXAMPLE), "--help"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0 and "--url" in run.stdout and "(default:" in run.stdout
