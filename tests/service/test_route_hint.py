"""The route hint over the served API: ``route_heading_deg`` on /act (JSON and binary), /act/batch
and OIP's parameters reaches the monitor, which judges a hinted junction passage on it; the traffic
log keeps it; a malformed hint is a 422 naming the field with nothing of its request recorded."""

from __future__ import annotations

import json
import secrets
import time

import httpx
import pytest

from sncm.clients import ActClient, ClientInputError
from sncm.monitor import IntakeRules, read_traffic

from .conftest import b64, serve, settings_for
from .test_timestamps import FOLLOW, LEFT, left_passages

TOKEN = secrets.token_hex(16)


@pytest.fixture(scope="module")
def served(tiny_monitor_bundles):
    with serve(settings_for(tiny_monitor_bundles["healthy"], admin_token=TOKEN)) as s:
        with ActClient(s.url, timeout=30.0, admin_token=TOKEN) as c:
            yield c


def drive(client: ActClient, passages, tag: str, hints=None) -> None:
    """Each passage as its own agent in one /act/batch call, ``hints[k]`` on every frame of passage k
    (None: no hint), then one follow_lane frame: the command changes and the passage closes."""
    for k, frames in enumerate(passages):
        agent = f"{tag}-{k}"
        n = len(frames)
        client.act_batch(
            [*frames, frames[-1]],
            [5.0] * (n + 1),
            [LEFT] * n + [FOLLOW],
            agent_ids=[agent] * (n + 1),
            route_headings=None if hints is None else [hints[k]] * n + [None],
        )


def lefts(client: ActClient) -> tuple[str, list[dict], dict]:
    time.sleep(IntakeRules.gap_s + 0.3)  # every agent silent for the gap: its last passage closes
    view = client.monitor()
    recent = [j for j in view["passages"]["recent"] if j["command"] == LEFT]
    return view["commands"][LEFT]["verdict"], recent, view["passages"]


@pytest.mark.slow
def test_the_monitor_judges_hinted_left_passages_on_their_hint(served, tiny_monitor_bundles, tmp_path):
    client = served
    passages = left_passages(8, seed=31)  # min_passages: a verdict
    client.reset_monitor()
    drive(client, passages, "plain")
    _, plain, _ = lefts(client)
    yaws = [j["features"][2] for j in plain]
    assert len(yaws) == 8 and min(yaws) > 20 and all("hint" not in j for j in plain)
    # the same frames with the route planning what they drive: judged on it, none unlike
    client.reset_monitor()
    drive(client, passages, "kept", hints=[y + 3.0 for y in yaws])
    state, kept, view = lefts(client)
    assert [j["hint"] for j in kept] == pytest.approx([y + 3.0 for y in yaws], abs=1e-6)
    assert not any(j["unlike"] for j in kept) and state == "following"
    assert view["counts"]["hinted"][LEFT] == 8 and view["timing"]["hinted"] == sum(len(p) for p in passages)
    # the route planned 60 deg more than each turn: every passage misses it, the command is not followed
    client.reset_monitor()
    drive(client, passages, "missed", hints=[y + 60.0 for y in yaws])
    state, missed, _ = lefts(client)
    assert all(j["unlike"] for j in missed) and state == "not_followed"
    # the traffic log keeps each frame's hint (a server of its own: the log is complete once it stops)
    log = tmp_path / "traffic.jsonl"
    with serve(settings_for(tiny_monitor_bundles["healthy"], traffic_log=log)) as s:
        with ActClient(s.url, timeout=30.0) as c:
            drive(c, passages[:1], "logged", hints=[-270.0])
    rows = read_traffic(log)
    assert [r.hint for r in rows] == [-270.0] * len(passages[0]) + [None]


def test_a_bad_hint_is_a_422_naming_it_and_nothing_is_recorded(served):
    client = served
    client.reset_monitor()
    frame = left_passages(1, seed=3)[0][0]
    client.act(frame, 5.0, LEFT, agent_id="car", route_heading_deg=30.0)
    url = client.config.base_url
    body = {"image": b64(frame.tobytes()), "speed": 5.0, "command": LEFT}
    assert httpx.post(url + "/act", json={**body, "route_heading_deg": None}).status_code == 200  # left out
    before = client.monitor()["passages"]["timing"]
    assert before["hinted"] == 1
    for bad in ("left", 400.0, True):
        r = httpx.post(url + "/act", json={**body, "route_heading_deg": bad})
        assert r.status_code == 422, (bad, r.text)
        assert "route_heading_deg" in r.text
    for bad in ("nan", "-361", "ninety"):
        r = httpx.post(
            url + "/act",
            content=frame.tobytes(),
            headers={"Content-Type": "application/octet-stream"},
            params={"speed": "5", "command": LEFT, "route_heading_deg": bad},
        )
        assert r.status_code == 422 and "route_heading_deg" in r.json()["error"], (bad, r.text)
    batch = {
        "frames": [
            {"image": b64(frame.tobytes()), "speed": 5.0, "command": LEFT, "route_heading_deg": h}
            for h in (10.0, "inf")
        ]
    }
    r = httpx.post(url + "/act/batch", json=batch)
    assert r.status_code == 422 and "frames.1.route_heading_deg" in r.text
    oip = {
        "inputs": [
            {"name": "image", "datatype": "UINT8", "shape": [1, 88, 200, 3], "data": frame.ravel().tolist()},
            {"name": "speed", "datatype": "FP32", "shape": [1, 1], "data": [5.0]},
            {"name": "command", "datatype": "INT32", "shape": [1], "data": [3]},
        ],
        "parameters": {"agent_id": "car", "route_heading_deg": [10.0, 20.0]},
    }
    r = httpx.post(url + "/v2/models/sncm/infer", json=oip)
    assert r.status_code == 422 and "parameters.route_heading_deg" in r.text
    assert client.monitor()["passages"]["timing"] == before  # nothing of the refused frames counted
    oip["parameters"]["route_heading_deg"] = "12.5"  # gRPC's string_param form
    assert httpx.post(url + "/v2/models/sncm/infer", json=oip).status_code == 200
    r = httpx.post(
        url + "/act",
        content=frame.tobytes(),
        headers={"Content-Type": "application/octet-stream"},
        params={"speed": "5", "command": LEFT, "route_heading_deg": "-270"},  # a roundabout's right
    )
    assert r.status_code == 200
    assert client.monitor()["passages"]["timing"]["hinted"] == before["hinted"] + 2
    with pytest.raises(ClientInputError, match="route_heading_deg"):  # the client checks it first
        client.act(frame, 5.0, LEFT, route_heading_deg=float("nan"))
    spec = json.loads(httpx.get(url + "/openapi.json").text)
    assert "route_heading_deg" in json.dumps(spec)  # the API docs name it
