"""Frame timestamps through the served /act: the monitor integrates the heading over the real
interval between an agent's frames, so one trajectory sent at 10 Hz and at 20 Hz gives the same
passages and verdicts; without timestamps /monitor says what it assumed; a bad timestamp is a 422
naming the field, and nothing of its request is recorded."""

from __future__ import annotations

import secrets
import time

import numpy as np
import pytest

from sncm.clients import ActClient, HTTPStatusError
from sncm.commands import Command
from sncm.monitor import IntakeRules

from .conftest import b64, serve, settings_for

LEFT, FOLLOW = Command.LEFT.label, Command.FOLLOW_LANE.label
TOKEN = secrets.token_hex(16)


def left_passages(n: int, seed: int) -> list[list[np.ndarray]]:
    from sncm.training.synthetic import passage_steers, render_road

    rng = np.random.default_rng(seed)
    return [[render_road(float(s), rng) for s in passage_steers(Command.LEFT, 50, rng)] for _ in range(n)]


def nudged(frame: np.ndarray) -> np.ndarray:
    """The frame with one pixel one level brighter: not a repeated frame, the same picture."""
    f = frame.copy()
    f[0, 0, 0] = f[0, 0, 0] + 1 if f[0, 0, 0] < 255 else 254
    return f


def drive(client: ActClient, passages, rate_hz: int, timestamps: bool, tag: str) -> None:
    """Each passage as its own agent at ``rate_hz``: at 20 Hz every 10 Hz frame is sent twice (the
    second nudged), as a client stepping twice as often sees nearly the same picture."""
    dt = 1.0 / rate_hz
    for k, frames in enumerate(passages):
        agent, t = f"{tag}-{k}", 100.0
        seq = [f for f in frames for f in ((f,) if rate_hz == 10 else (f, nudged(f)))] + [frames[-1]]
        for i, f in enumerate(seq):
            cmd = LEFT if i < len(seq) - 1 else FOLLOW  # the command changes: the passage closes
            client.act(f, 5.0, cmd, agent_id=agent, timestamp=t if timestamps else None)
            t += dt


def left_view(client: ActClient) -> tuple[str, list[float], dict]:
    time.sleep(IntakeRules.gap_s + 0.3)  # every agent silent for the gap: its last passage closes
    view = client.monitor()
    recent = [j for j in view["passages"]["recent"] if j["command"] == LEFT]
    return view["commands"][LEFT]["verdict"], [j["features"][2] for j in recent], view["passages"]


@pytest.fixture(scope="module")
def served(tiny_monitor_bundles):
    with serve(settings_for(tiny_monitor_bundles["healthy"], admin_token=TOKEN)) as s:
        with ActClient(s.url, timeout=30.0, admin_token=TOKEN) as c:
            yield c


@pytest.mark.slow
def test_the_same_trajectories_at_10_and_20_hz_give_the_same_headings_and_verdicts(served):
    passages = left_passages(8, seed=21)  # min_passages: a verdict
    out = {}
    for hz in (10, 20):
        served.reset_monitor()
        drive(served, passages, hz, True, f"hz{hz}")
        out[hz] = left_view(served)
    (v10, yaw10, _), (v20, yaw20, p20) = out[10], out[20]
    assert len(yaw10) == len(yaw20) == 8
    assert max(abs(a - b) for a, b in zip(yaw10, yaw20, strict=True)) < 2.0
    assert min(abs(y) for y in yaw10) > 20  # the passages turn: the comparison is not of zeros
    assert v10 == v20 and v10 in ("following", "not_followed")
    assert p20["timing"]["untimed"] == 0 and p20["timing"]["note"] is None
    # without timestamps, 20 Hz frames are taken at the reference's 0.1 s: twice the heading, and said
    served.reset_monitor()
    drive(served, passages[:2], 20, False, "untimed")
    _, yaw_untimed, p = left_view(served)
    assert yaw_untimed[0] == pytest.approx(2 * yaw20[0], rel=0.1)
    assert p["timing"]["untimed"] > 0 and "frame period of 0.1 s" in p["timing"]["note"]


def _status(fn) -> tuple[int, str]:
    try:
        fn()
    except HTTPStatusError as exc:
        return exc.status_code, str(exc)
    return 200, ""


def test_a_bad_timestamp_is_a_422_naming_it_and_nothing_is_recorded(served, tiny_monitor_bundles):
    import httpx

    served.reset_monitor()
    frame = left_passages(1, seed=3)[0][0]
    served.act(frame, 5.0, LEFT, agent_id="car", timestamp=10.0)
    before = served.monitor()["passages"]["timing"]
    url = served.config.base_url
    bodies = [
        ({"timestamp": -1.0}, "timestamp"),
        ({"timestamp": "soon"}, "timestamp"),
        ({"timestamp": 9.0}, "timestamp"),  # goes back for the agent
    ]
    for extra, field in bodies:
        body = {"image": b64(frame.tobytes()), "speed": 5.0, "command": LEFT, "agent_id": "car", **extra}
        r = httpx.post(url + "/act", json=body)
        assert r.status_code == 422, (extra, r.text)
        assert field in r.text
    r = httpx.post(
        url + "/act",
        content=frame.tobytes(),
        headers={"Content-Type": "application/octet-stream"},
        params={"speed": "5", "command": LEFT, "agent_id": "car", "timestamp": "nan"},
    )
    assert r.status_code == 422 and "timestamp" in r.json()["error"]
    batch = {
        "frames": [
            {"image": b64(frame.tobytes()), "speed": 5.0, "command": LEFT, "agent_id": "b", "timestamp": t}
            for t in (2.0, 1.0)
        ]
    }
    r = httpx.post(url + "/act/batch", json=batch)
    assert r.status_code == 422 and "frames.1.timestamp" in r.text
    oip = {
        "inputs": [
            {"name": "image", "datatype": "UINT8", "shape": [1, 88, 200, 3], "data": frame.ravel().tolist()},
            {"name": "speed", "datatype": "FP32", "shape": [1, 1], "data": [5.0]},
            {"name": "command", "datatype": "INT32", "shape": [1], "data": [3]},
        ],
        "parameters": {"agent_id": "car", "timestamp": [11.0, 12.0]},
    }
    r = httpx.post(url + "/v2/models/sncm/infer", json=oip)
    assert r.status_code == 422 and "parameters.timestamp" in r.text
    assert served.monitor()["passages"]["timing"] == before  # nothing of the refused frames counted
    oip["parameters"]["timestamp"] = 11.0
    assert httpx.post(url + "/v2/models/sncm/infer", json=oip).status_code == 200
    assert served.monitor()["passages"]["timing"]["timestamped"] == before["timestamped"] + 1
    assert _status(lambda: served.act(frame, 5.0, LEFT, agent_id="car", timestamp=10.5))[0] == 422
