"""Steering monitor: the O(1) running D_B equals the batch formula; FIFO eviction; drift; consistency."""

from __future__ import annotations

import numpy as np
import pytest

from sncm.commands import N_COMMANDS
from sncm.monitor import CommandWindow, IntakeRules, consistency_table
from sncm.service.monitor import SteeringMonitor
from sncm.steering import bhattacharyya_distance, histogram, smoothed_prior

MEANS = (0.0, -0.45, 0.45, 0.0)
SDS = (0.06, 0.15, 0.15, 0.03)


def _priors(seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack(
        [smoothed_prior(np.clip(rng.normal(m, s, 5000), -1, 1)) for m, s in zip(MEANS, SDS, strict=True)]
    )


def test_running_distance_matches_the_batch_formula_through_evictions():
    prior = _priors()[1]
    w = CommandWindow(prior, capacity=50, threshold=0.5, min_samples=10)
    rng = np.random.default_rng(3)
    steers = np.clip(rng.normal(-0.2, 0.3, 537), -1, 1)
    bins = np.floor((steers + 1) / 0.01).clip(0, 199).astype(int)
    for i, b in enumerate(bins):
        w.add(int(b))
        window = steers[max(0, i - 49) : i + 1]  # the last 50 served
        assert w.size == len(window)
        assert w.distance() == pytest.approx(bhattacharyya_distance(histogram(window), prior), abs=1e-9)
        assert np.allclose(w.histogram(), histogram(window))


def test_no_verdict_before_min_samples_then_drift_when_far_from_prior():
    prior = _priors()[1]  # left: mass around -0.45
    w = CommandWindow(prior, capacity=40, threshold=0.5, min_samples=30)
    assert w.distance() is None and not w.drifting()
    for _ in range(29):
        w.add(160)  # steer +0.6: far from the left prior
    assert w.distance() > 0.5 and not w.drifting()  # far, but too few samples for a verdict
    w.add(160)
    assert w.drifting()


def test_frame_window_distance_rises_on_mismatch_but_decides_nothing_without_a_reference():
    priors = _priors()
    mon = SteeringMonitor(priors, thresholds=np.full(4, 0.3), capacity=400, min_samples=200)
    rng = np.random.default_rng(1)
    for c, (m, s) in enumerate(zip(MEANS, SDS, strict=True)):
        mon.observe(np.full(400, c), np.clip(rng.normal(m, s, 400), -1, 1))
    assert [s["distance_above_threshold"] for s in mon.state()] == [False] * 4
    mon.observe(np.full(400, 1), np.clip(rng.normal(0.45, 0.15, 400), -1, 1))  # told left, steered right
    state = {s["command"]: s for s in mon.state()}
    assert state["left"]["distance_above_threshold"] and state["left"]["distance"] > 1.0
    assert not any(state[c]["distance_above_threshold"] for c in ("follow_lane", "right", "straight"))
    # the verdict comes from passages, and there is no passage reference here: uncalibrated, not drifting
    assert {s["verdict"] for s in mon.state()} == {"uncalibrated"} and not state["left"]["drifting"]
    mon.reset()
    assert all(s["samples"] == 0 and s["distance"] is None for s in mon.state())


def test_consistency_is_the_posterior_under_equal_odds():
    priors = _priors()
    table = consistency_table(priors)
    assert table.shape == (200, N_COMMANDS)
    assert np.allclose(table.sum(axis=1), 1.0)
    mon = SteeringMonitor(priors, np.full(4, 1.0), 100, 50)
    p, post = mon.consistency(np.array([1, 1, 2]), np.array([-0.45, 0.45, 0.45]))
    assert (
        p[0] > 0.9 and p[1] < 0.1 and p[2] > 0.9
    )  # left steer under left: consistent; right under left: not
    assert np.allclose(post.sum(axis=1), 1.0)
    b = 55  # steer -0.445
    assert post[0] == pytest.approx(priors[:, b] / priors[:, b].sum())


def test_snapshot_is_plain_json_with_history():
    import json

    clock = iter(np.arange(0, 100, 0.5).tolist())
    mon = SteeringMonitor(
        _priors(), np.full(4, 1.0), 20, 10, history_interval_s=1.0, clock=lambda: next(clock)
    )
    for _ in range(6):
        mon.observe(np.array([0, 3]), np.array([0.01, -0.02]))
    snap = json.loads(json.dumps(mon.snapshot(), allow_nan=False))
    fl = snap["commands"]["follow_lane"]
    assert fl["samples"] == 6 and len(fl["histogram"]) == 200 and len(fl["prior"]) == 200
    assert len(fl["history"]) == 3  # one point a second, observations every half second
    assert snap["commands"]["left"]["distance"] is None


def _monitor(**kw):
    priors = np.stack(
        [
            smoothed_prior(np.clip(np.random.default_rng(i).normal(m, 0.1, 5000), -1, 1))
            for i, m in enumerate((0.0, -0.4, 0.4, 0.0))
        ]
    )
    return SteeringMonitor(priors, np.full(4, 0.2), 100, 100, intake=IntakeRules(**kw))


def test_one_agent_cannot_hold_more_than_its_share_of_a_full_window():
    mon = _monitor(agent_share=0.5)
    rng = np.random.default_rng(0)
    for _ in range(20):  # a car, then a flood of right steers at 10x its rate, interleaved
        mon.observe(np.full(10, 1), np.clip(rng.normal(-0.4, 0.1, 10), -1, 1), agents=["car-1"] * 10)
        mon.observe(np.full(100, 1), np.full(100, 0.9), agents=["flood"] * 100)
    w = mon.windows[1]
    assert w.size == 100  # the window is full...
    assert w.agents()["flood"] <= 51  # ...and the flood holds its share, not 10/11 of it
    snap = mon.snapshot()
    flood = next(a for a in snap["agents"] if a["agent"] == "flood")
    assert flood["left_out"] > 1000 and snap["left_out"]["agent_share"] >= flood["left_out"]
    assert flood["in_window"]["left"] == w.agents()["flood"]
    alone = _monitor(agent_share=0.5)  # a lone agent is not capped: one car fills its own window
    alone.observe(np.full(300, 1), np.full(300, -0.4), agents=["car-1"] * 300)
    assert alone.windows[1].size == 100 and alone.skipped["agent_share"] == 0
    two = _monitor(agent_share=0.5)  # two cars with uneven traffic still fill the window
    two.observe(np.full(150, 1), np.full(150, -0.4), agents=["a"] * 150)
    two.observe(np.full(20, 1), np.full(20, -0.4), agents=["b"] * 20)
    assert two.windows[1].size == 100
    with pytest.raises(ValueError, match="at least|0.5, 1"):
        _monitor(agent_share=0.25)


def test_stationary_and_repeated_frames_are_left_out():
    mon = _monitor(frame_min_speed=0.5, skip_repeats=True)
    mon.observe(
        np.zeros(4, int),
        np.zeros(4),
        speeds=np.array([0.0, 0.2, 3.0, 3.0]),
        agents=["a", "a", "a", "a"],
        digests=[1, 2, 3, 3],
    )
    assert mon.windows[0].size == 1
    assert mon.skipped == {"stationary": 2, "repeated": 1, "agent_share": 0}
    mon.observe(np.zeros(2, int), np.zeros(2), speeds=np.array([3.0, 3.0]), agents=["b", "a"], digests=[3, 4])
    assert mon.windows[0].size == 3  # the same frame from another agent counts; a new one from "a" too


def test_a_manifest_whose_window_and_thresholds_disagree_is_refused(tiny_bundle):
    from sncm.errors import BundleError
    from sncm.manifest import load_bundle_manifest

    m = load_bundle_manifest(tiny_bundle)
    bad = m.model_copy(update={"drift": m.drift.model_copy(update={"window": m.memory_capacity * 2})})
    with pytest.raises(BundleError, match="calibrated for windows of"):
        SteeringMonitor.from_manifest(bad)
    bad = m.model_copy(update={"drift": m.drift.model_copy(update={"min_samples": m.memory_capacity + 1})})
    with pytest.raises(BundleError, match="no verdict ever"):
        SteeringMonitor.from_manifest(bad)
