"""The frame window on served traffic: healthy validation frames stay under the exporter's D_B
threshold; a mismatched `left` goes over it. (The tiny bundle's reference comes from unstructured
synthetic frames, so it has no passage verdicts: these tests are about the frame window, which is
shown but decides nothing; the passage verdicts are tested in test_passage_verdicts.py.)

The tiny bundle's branches follow the road they see (the synthetic data's turn commands include the
approach to the junction), so `left` requests on frames whose road bends right make the healthy
model steer right: the command mismatch the monitor exists to catch, produced by the frames alone.
"""

from __future__ import annotations

import httpx
import numpy as np
import pytest

from sncm.commands import COMMAND_NAMES, Command

from .conftest import ADMIN_TOKEN, b64, copy_bundle, post_all, road_frames, serve, settings_for, val_frames

AUTH = {"Authorization": f"Bearer {ADMIN_TOKEN}"}


def _bodies(rgb, speeds, commands, command_override=None):
    return [
        {"image": b64(f.tobytes()), "speed": float(s), "command": command_override or COMMAND_NAMES[c]}
        for f, s, c in zip(rgb, speeds, commands, strict=True)
    ]


def _batches(rgb, speeds, commands, idx, size=40):
    return [
        {"frames": _bodies(rgb[idx[i : i + size]], speeds[idx[i : i + size]], commands[idx[i : i + size]])}
        for i in range(0, len(idx), size)
    ]


def test_healthy_validation_traffic_does_not_drift(tiny_bundle, tiny_val_dir):
    rgb, speeds, commands = val_frames(tiny_val_dir)
    with serve(settings_for(tiny_bundle)) as s, httpx.Client(base_url=s.url) as c:
        window = c.get("/monitor").json()["window"]
        # The model's own validation traffic, each frame three times so every window is full (N = 200)
        # even without the frames slower than 0.5 m/s (left out of the monitor), in /act/batch calls
        # of 40 from 4 concurrent clients.
        replies = post_all(
            s.url,
            _batches(rgb, speeds, commands, np.tile(np.arange(len(rgb)), 3)),
            workers=4,
            path="/act/batch",
        )
        assert all(r.status_code == 200 for r in replies)
        mon = c.get("/monitor").json()
        for name in COMMAND_NAMES:
            m = mon["commands"][name]
            assert m["samples"] == window >= m["min_samples"], name  # a verdict is due...
            assert not m["distance_above_threshold"] and m["distance"] <= m["threshold"], (
                name,
                m["distance"],
                m["threshold"],
            )
        actions = [a for r in replies for a in r.json()["actions"]]
        assert np.median([a["consistency"] for a in actions]) > 0.5
        metrics = c.get("/metrics").text
        assert 'sncm_drift{command="left"} 0.0' in metrics
        assert 'sncm_monitor_verdict{command="left",state="uncalibrated"} 1.0' in metrics
        assert all(m["verdict"] == "uncalibrated" for m in mon["commands"].values())


@pytest.mark.slow
def test_left_requests_on_right_bending_roads_flag_left(tiny_bundle, tiny_val_dir, tmp_path):
    rgb, speeds, commands = val_frames(tiny_val_dir)
    right_roads = road_frames(np.random.default_rng(7).uniform(0.5, 0.8, 64), seed=7)
    with serve(settings_for(tiny_bundle)) as s, httpx.Client(base_url=s.url) as c:
        window = c.get("/monitor").json()["window"]
        others = np.flatnonzero(commands != Command.LEFT)  # the other commands get healthy traffic
        assert all(
            r.status_code == 200
            for r in post_all(
                s.url, _batches(rgb, speeds, commands, np.tile(others, 2)), workers=2, path="/act/batch"
            )
        )
        flagged_at = None
        for i in range(window):
            body = {
                "image": b64(right_roads[i % len(right_roads)].tobytes()),
                "speed": 4.0,
                "command": "left",
            }
            reply = c.post("/act", json=body).json()
            assert reply["steer"] > 0 and reply["consistency"] < 0.5  # the road, not the command, steers
            if (
                flagged_at is None
                and c.get("/monitor").json()["commands"]["left"]["distance_above_threshold"]
            ):
                flagged_at = i + 1
        assert flagged_at is not None and flagged_at <= window
        mon = c.get("/monitor").json()["commands"]
        assert mon["left"]["distance"] > mon["left"]["threshold"]
        assert not any(mon[n]["distance_above_threshold"] for n in ("follow_lane", "right", "straight"))
        metrics = c.get("/metrics").text
        assert 'sncm_steering_distance{command="left"}' in metrics
        assert 'sncm_drift{command="left"} 0.0' in metrics  # the verdict is not the frame window's
        # a new window forgets it; so does a reload (the new bundle's priors and thresholds)
        assert c.post("/monitor/reset", headers=AUTH).status_code == 200
        assert not c.get("/monitor").json()["commands"]["left"]["distance_above_threshold"]
        for _ in range(window):  # one frame sent over and over is one observation
            c.post("/act", json={"image": b64(right_roads[0].tobytes()), "speed": 4.0, "command": "left"})
        mon = c.get("/monitor").json()
        assert mon["commands"]["left"]["samples"] == 1 and mon["left_out"]["repeated"] == window - 1
        assert not mon["commands"]["left"]["distance_above_threshold"]
        for i in range(window):
            img = right_roads[(i + 1) % len(right_roads)]
            c.post("/act", json={"image": b64(img.tobytes()), "speed": 4.0, "command": "left"})
        assert c.get("/monitor").json()["commands"]["left"]["distance_above_threshold"]
        relabelled = copy_bundle(tiny_bundle, tmp_path / "v2", version="v2")
        r = c.post("/admin/reload", headers=AUTH, json={"bundle": str(relabelled)})
        assert r.status_code == 200 and r.json()["serving"]["model_version"] == "v2"
        assert c.get("/monitor").json()["commands"]["left"]["samples"] == 0
