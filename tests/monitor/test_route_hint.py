"""The route hint (``route_heading_deg``): a junction passage that carries one is judged on how far its
implied heading change misses it, with a tolerance calibrated from the demonstrations' residuals
(implied against recorded heading change); passages without one, and follow_lane's, are judged as
before; the traffic log keeps the hint so a replay can judge the same traffic with and without it."""

from __future__ import annotations

import numpy as np
import pytest

from sncm.monitor import PassageMonitor, ReferenceConfig, TrafficRow
from sncm.monitor.reference import build_reference
from sncm.monitor.rules import PassageRules, yaw_steps

FOLLOW, LEFT = 0, 1
RULES = PassageRules()


def turn_steer(degrees: float, frames: int = 40, speed: float = 5.0) -> float:
    """The constant steer whose passage of ``frames`` at ``speed`` turns ``degrees`` (left > 0)."""
    lo, hi = -1.0, 0.0  # left is a negative steer
    for _ in range(60):
        mid = (lo + hi) / 2
        if yaw_steps(np.full(frames, mid), np.full(frames, speed), RULES).sum() > degrees:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2


def episode(turn_deg: float, rng, heading_scale: float | None = 1.0) -> dict:
    """follow_lane, a left passage turning ``turn_deg``, follow_lane; ``heading`` recorded as the
    implied heading times ``heading_scale`` (None: no orientation recorded)."""
    steer = np.concatenate([np.zeros(30), np.full(40, turn_steer(turn_deg)), np.zeros(30)])
    steer += rng.normal(0, 0.002, len(steer))
    command = np.array([FOLLOW] * 30 + [LEFT] * 40 + [FOLLOW] * 30)
    speed = np.full(len(steer), 5.0)
    ep = {"command": command, "steer": steer, "speed": speed}
    if heading_scale is not None:
        yaw = np.concatenate([[0.0], np.cumsum(yaw_steps(steer, speed, RULES))[:-1]])
        ep["heading"] = np.radians(yaw * heading_scale)
    return ep


def reference(heading_scale: float | None = 1.0):
    rng = np.random.default_rng(0)
    eps = [episode(float(t), rng, heading_scale) for t in rng.uniform(70, 100, 60)]
    return build_reference(eps, RULES, ReferenceConfig())


def drive(pm: PassageMonitor, agent: str, turn_deg: float, hint: float | None, command: int = LEFT):
    """One passage of ``command`` turning ``turn_deg`` with ``hint`` on each frame, then follow_lane."""
    steer = turn_steer(turn_deg) if turn_deg else 0.0
    t = 0.0
    for _ in range(40):
        pm.feed(command, steer, 5.0, agent, False, t, hint=hint)
        t += 0.1
    if command != FOLLOW:
        pm.feed(FOLLOW, 0.0, 5.0, agent, False, t)
    pm.close_idle(t + 1e6)  # the follow_lane passage closes too: the junction one is complete
    return next(j for j in reversed(pm.recent) if j.agent == agent and j.command == command)


def test_the_tolerance_comes_from_the_demonstrations_residuals():
    exact = reference().commands["left"]
    assert exact.calibrated and exact.hint_passages == 60
    assert exact.hint_tolerance_deg == ReferenceConfig().hint_floor_deg  # residuals ~0: the floor
    assert exact.hint_unlike_out_of_sample == 0
    # a recorded heading 20 % short of the implied one: residuals 14-20 deg, the tolerance above them
    off = reference(heading_scale=0.8).commands["left"]
    assert 1.5 * 14 < off.hint_tolerance_deg <= 1.5 * 20 + 0.5
    none = reference(heading_scale=None).commands["left"]
    assert none.calibrated and none.hint_tolerance_deg is None and none.hint_passages == 0
    assert reference().commands["follow_lane"].hint_tolerance_deg is None  # junction commands only


def test_a_hinted_passage_is_judged_on_its_hint_and_an_unhinted_one_as_before():
    pm = PassageMonitor(reference())
    shallow = drive(pm, "a", 45, None)
    assert shallow.unlike and shallow.hint is None  # a 45 deg left is unlike 70-100 deg demonstrations
    hinted = drive(pm, "b", 45, 45.0)
    assert not hinted.unlike and hinted.hint == 45.0  # the route planned 45 deg: followed
    missed = drive(pm, "c", 0, 45.0)
    assert missed.unlike and missed.hint == 45.0  # straight on where the route turns 45 deg
    near = drive(pm, "d", 45, 45.0 + 0.9 * ReferenceConfig().hint_floor_deg)
    far = drive(pm, "e", 45, 45.0 + 1.1 * ReferenceConfig().hint_floor_deg)
    assert not near.unlike and far.unlike  # the tolerance is the line
    assert pm.counts["hinted"][LEFT] == 4 and pm.timing.hinted == 4 * 40
    lane = drive(pm, "f", 0, 45.0, command=FOLLOW)
    assert lane.hint is None  # follow_lane: the hint is ignored


def test_without_recorded_orientation_the_default_tolerance_applies():
    pm = PassageMonitor(reference(heading_scale=None))
    default = ReferenceConfig().hint_default_deg
    assert not drive(pm, "a", 60, 60 + 0.9 * default).unlike
    assert drive(pm, "b", 60, 60 + 1.1 * default).unlike


def test_a_traffic_row_keeps_the_hint_with_or_without_a_timestamp():
    import json

    for row in (
        TrafficRow(1.0, "a", LEFT, -0.2, 5.0, 7, None, 45.0),
        TrafficRow(1.0, "a", LEFT, -0.2, 5.0, 7, 3.5, -270.0),
        TrafficRow(1.0, "a", LEFT, -0.2, 5.0, 7, 3.5, None),
        TrafficRow(1.0, "a", LEFT, -0.2, 5.0, 7),
    ):
        back = TrafficRow.parse(json.loads(row.to_json()))
        assert back == row
        assert len(json.loads(row.to_json())) == 6 + (row.timestamp is not None or row.hint is not None) + (
            row.hint is not None
        )
    with pytest.raises(ValueError, match="6 to 8 fields"):
        TrafficRow.parse([1.0, "a", "left", 0.0, 5.0, 7, None, 1.0, 2.0])
