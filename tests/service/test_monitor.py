"""Steering monitor: the O(1) running D_B equals the batch formula; FIFO eviction; drift; consistency."""

from __future__ import annotations

import numpy as np
import pytest

from sncm.commands import N_COMMANDS
from sncm.service.monitor import CommandWindow, SteeringMonitor, consistency_table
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


def test_healthy_window_does_not_drift_and_mismatch_does():
    priors = _priors()
    mon = SteeringMonitor(priors, thresholds=np.full(4, 0.3), capacity=400, min_samples=200)
    rng = np.random.default_rng(1)
    for c, (m, s) in enumerate(zip(MEANS, SDS, strict=True)):
        mon.observe(np.full(400, c), np.clip(rng.normal(m, s, 400), -1, 1))
    assert [s["drifting"] for s in mon.state()] == [False] * 4
    mon.observe(np.full(400, 1), np.clip(rng.normal(0.45, 0.15, 400), -1, 1))  # told left, steered right
    state = {s["command"]: s for s in mon.state()}
    assert state["left"]["drifting"] and state["left"]["distance"] > 1.0
    assert not any(state[c]["drifting"] for c in ("follow_lane", "right", "straight"))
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
