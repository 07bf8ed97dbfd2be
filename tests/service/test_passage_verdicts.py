"""The served monitor's verdict on a small command-blind bundle against a small healthy one.

Both bundles come from the tiny checkpoint, the blind one with every branch set to follow_lane's
weights (``sncm-export --command-blind``); both get the same monitor reference, built from
passage-shaped demonstrations (``write_passage_episodes``: left turns peak near -0.45). The traffic is
left passages whose frames show the turn being driven (roads bending with the expert's steer), one
agent per passage, as a simulator client sends them. The healthy left branch reads the bend and steers
like a demonstration; the follow_lane branch was only trained on near-straight roads (steer sd 0.06)
and turns less than any demonstration into a bend of -0.45: passage by passage its peaks and heading
change are mostly inside the widened intervals, but the window's turns end more than 20 % short of
the demonstrations' mean heading change (the heading shift test), so ``left`` is not followed.
"""

from __future__ import annotations

import httpx
import numpy as np
import pytest

from sncm.commands import Command

from .conftest import b64, serve, settings_for


@pytest.fixture(scope="module")
def bundles(tiny_monitor_bundles):
    return tiny_monitor_bundles


def left_passages(n: int, seed: int) -> list[list[np.ndarray]]:
    from sncm.training.synthetic import passage_steers, render_road

    rng = np.random.default_rng(seed)
    return [[render_road(float(s), rng) for s in passage_steers(Command.LEFT, 50, rng)] for _ in range(n)]


def drive(url: str, passages: list[list[np.ndarray]]) -> dict:
    with httpx.Client(base_url=url, timeout=30) as c:
        for k, frames in enumerate(passages):
            agent = f"car-{k}"
            for f in frames:
                body = {"image": b64(f.tobytes()), "speed": 5.0, "command": "left", "agent_id": agent}
                assert c.post("/act", json=body).status_code == 200
            end = {
                "image": b64(frames[-1].tobytes()),
                "speed": 5.0,
                "command": "follow_lane",
                "agent_id": agent,
            }
            assert c.post("/act", json=end).status_code == 200  # the command changes: the passage closes
        view = c.get("/monitor").json()
        view["metrics"] = c.get("/metrics").text
        return view


def test_manifest_carries_the_reference_and_marks_the_blind_bundle(bundles):
    import json

    for name, path in bundles.items():
        m = json.loads((path / "manifest.json").read_text())
        assert m["format_version"] == 4 and m["monitor"]["method"] == "expert_passages"
        assert m["monitor"]["commands"]["left"]["bounds"]["peak_left"][0] > 0.2
        assert m["training"]["command_blind"] is (name == "blind")


@pytest.mark.slow
def test_command_blind_bundle_is_flagged_on_left_and_the_healthy_one_is_not(bundles):
    passages = left_passages(12, seed=11)
    views = {}
    for name, path in bundles.items():
        with serve(settings_for(path)) as s:
            views[name] = drive(s.url, passages)
    healthy, blind = views["healthy"]["commands"]["left"], views["blind"]["commands"]["left"]
    assert healthy["steering"]["passages"] == blind["steering"]["passages"] == 12
    assert healthy["verdict"] == "following" and healthy["steering"]["flagged"] < healthy["steering"]["alarm"]
    assert not healthy["steering"]["turns_short"]
    assert blind["verdict"] == "not_followed" and blind["drifting"]
    ref_turn = blind["steering"]["turn_deg_reference"]
    assert blind["steering"]["turns_short"] and blind["steering"]["mean_turn_deg"] < 0.8 * ref_turn
    m = views["blind"]["metrics"]
    assert 'sncm_monitor_verdict{command="left",state="not_followed"} 1.0' in m
    assert (
        'sncm_monitor_verdict{command="right",state="no_verdict"} 1.0' in m
    )  # "no verdict yet", not "following"
    assert 'sncm_drift{command="left"} 1.0' in m
    assert 'sncm_monitor_verdict{command="left",state="following"} 1.0' in views["healthy"]["metrics"]
    # the other commands saw one short follow_lane frame per passage: no verdict, not "following"
    assert views["blind"]["commands"]["right"]["verdict"] == "no_verdict"
    recent = views["blind"]["passages"]["recent"]
    assert recent and all(p["command"] in ("left", "follow_lane") for p in recent)


def test_a_bundle_exported_before_passages_loads_with_an_uncalibrated_monitor(bundles, tmp_path):
    import json
    import shutil

    from sncm.manifest import load_bundle_manifest, verify_bundle_files
    from sncm.service.monitor import SteeringMonitor

    old = tmp_path / "format2"
    shutil.copytree(bundles["healthy"], old)
    m = json.loads((old / "manifest.json").read_text())
    m["format_version"] = 2
    del m["monitor"]
    (old / "manifest.json").write_text(json.dumps(m))
    manifest = load_bundle_manifest(old)
    verify_bundle_files(old, manifest)
    mon = SteeringMonitor.from_manifest(manifest)
    for k, frames in enumerate(left_passages(9, seed=3)):
        mon.observe(
            [int(Command.LEFT)] * len(frames),
            [0.0] * len(frames),
            [5.0] * len(frames),
            [f"c{k}"] * len(frames),
        )
        mon.observe([int(Command.FOLLOW_LANE)], [0.0], [5.0], [f"c{k}"])
    snap = mon.snapshot()
    assert snap["passages"]["calibrated"] is False
    assert snap["commands"]["left"]["verdict"] == "uncalibrated" and not snap["commands"]["left"]["drifting"]
    assert snap["passages"]["counts"]["judged"]["left"] == 9  # passages are still cut and counted
