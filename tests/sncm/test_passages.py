"""The passage statistic, its reference from demonstrations, and the verdicts built on them."""

from __future__ import annotations

import numpy as np
import pytest

from sncm.commands import Command
from sncm.passages import (
    PassageMonitor,
    PassageRules,
    ReferenceConfig,
    alarm_count,
    binom_tail,
    build_reference,
    episodes_from_targets,
    peaks,
)

L, R, S, F = int(Command.LEFT), int(Command.RIGHT), int(Command.STRAIGHT), int(Command.FOLLOW_LANE)


def turn(direction: float, rng, frames: int = 60, peak: float = 0.4) -> np.ndarray:
    """A steer series like a junction passage: approach near 0, a turn of ``peak``, straightening."""
    t = np.linspace(0, 1, frames)
    shape = np.exp(-(((t - 0.6) / 0.12) ** 2))
    return direction * peak * shape + rng.normal(0, 0.01, frames)


def demo_episodes(n: int, seed: int = 0) -> list[dict]:
    """Episodes of follow_lane / turn / follow_lane, alternating left, right and straight turns."""
    rng = np.random.default_rng(seed)
    eps = []
    for e in range(n):
        cmd, d = [(L, -1.0), (R, 1.0), (S, 0.0)][e % 3]
        lane = rng.normal(0, 0.02, 80)
        steer = np.concatenate([lane, turn(d, rng, peak=rng.uniform(0.35, 0.45)), lane])
        command = np.array([F] * 80 + [cmd] * 60 + [F] * 80)
        eps.append({"command": command, "steer": steer, "speed": np.full(len(steer), 5.0)})
    return eps


@pytest.fixture(scope="module")
def reference() -> dict:
    return build_reference(demo_episodes(300), PassageRules(), ReferenceConfig())


def test_peaks_are_the_running_mean_extremes():
    s = np.array([0, 0, -0.5, -0.5, -0.5, 0, 0.2, 0.2, 0.2, 0.2, 0.2, 0])
    left, right = peaks(s, 3)
    assert left == pytest.approx(0.5) and right == pytest.approx(0.2)
    assert peaks(np.zeros(20), 5) == (0.0, 0.0)


def test_reference_intervals_separate_turning_from_going_straight(reference):
    left = reference["commands"]["left"]
    assert left["bounds"]["peak_left"][0] > 0.2  # a left passage must turn left this much
    assert left["bounds"]["peak_right"][1] < 0.15
    straight = reference["commands"]["straight"]
    assert straight["bounds"]["peak_left"][1] < 0.15 and straight["bounds"]["peak_right"][1] < 0.15
    # the demonstrations' own out-of-sample rate is small, so the alarm count is small too
    assert left["unlike_rate_upper"] < 0.1 and 2 <= left["alarm"] <= 6


def test_alarm_count_is_the_smallest_with_a_small_enough_tail():
    c = alarm_count(20, 0.02, 1e-3)
    assert binom_tail(c, 20, 0.02) <= 1e-3 < binom_tail(c - 1, 20, 0.02)
    assert binom_tail(0, 5, 0.3) == pytest.approx(1.0)


def drive(
    pm: PassageMonitor, cmd: int, steers: np.ndarray, agent: str, t0: float, speed: float = 5.0
) -> float:
    t = t0
    for s in steers:
        pm.feed(cmd, float(s), speed, agent, False, t)
        t += 0.1
    pm.feed(F, 0.0, speed, agent, False, t)  # the command changes: the passage closes
    return t + 0.1


def test_left_passages_driven_straight_are_flagged_within_a_few_passages(reference):
    rng = np.random.default_rng(1)
    pm = PassageMonitor(reference)
    t = 0.0
    for k in range(reference["min_passages"]):
        t = drive(pm, L, turn(-1.0, rng), f"car-{k}", t)
    v = pm.verdicts()[L]
    assert v["state"] == "following" and v["steering"]["flagged"] == 0
    alarm = reference["commands"]["left"]["alarm"]
    for k in range(alarm):
        assert pm.verdicts()[L]["state"] == "following"
        t = drive(pm, L, turn(0.0, rng), f"blind-{k}", t)  # the junction driven straight under "left"
    assert pm.verdicts()[L]["state"] == "not_followed"
    assert pm.verdicts()[R]["state"] == "no_verdict"  # nothing seen of right yet


def test_no_verdict_until_enough_passages_and_uncalibrated_without_a_reference(reference):
    rng = np.random.default_rng(2)
    pm = PassageMonitor(reference)
    drive(pm, R, turn(1.0, rng), "a", 0.0)
    v = pm.verdicts()[R]
    assert v["state"] == "no_verdict" and v["steering"]["passages"] == 1 and v["steering"]["needed"] == 8
    bare = PassageMonitor(None)
    for k in range(12):
        drive(bare, R, turn(0.0, rng), f"x{k}", 10.0 * k)
    assert {v["state"] for v in bare.verdicts()} == {"uncalibrated"}


def test_frozen_and_stalled_passages_feed_the_input_verdict(reference):
    rng = np.random.default_rng(3)
    pm = PassageMonitor(reference)
    t = 0.0
    for k in range(12):  # frozen camera: every frame after the first repeats
        for i, s in enumerate(turn(-1.0, rng)):
            pm.feed(L, float(s), 5.0, f"f{k}", i > 0, t)
            t += 0.1
        pm.feed(F, 0.0, 5.0, f"f{k}", False, t)
    v = pm.verdicts()[L]
    assert v["steering"]["passages"] == 0  # no frame was left to judge the steering on
    assert v["interrupted"]["flagged"] >= reference["commands"]["left"]["interrupted_alarm"]
    assert v["state"] == "not_followed"
    pm.reset()
    for k in range(12):  # stalled: 15 s standing still in each passage, then a normal turn
        for _ in range(150):
            pm.feed(R, 0.0, 0.0, f"s{k}", False, t)
            t += 0.1
        t = drive(pm, R, turn(1.0, rng), f"s{k}", t)
    v = pm.verdicts()[R]
    assert v["steering"]["flagged"] == 0 and v["interrupted"]["flagged"] >= 2 and v["state"] == "not_followed"


def test_a_silent_agent_closes_its_passage_after_the_gap(reference):
    rng = np.random.default_rng(4)
    pm = PassageMonitor(reference, gap_s=2.0)
    for i, s in enumerate(turn(-1.0, rng)):
        pm.feed(L, float(s), 5.0, "a", False, 0.1 * i)
    assert pm.counts["passages"][L] == 0 and pm.open_passages() == 1
    pm.close_idle(5.9 + 1.5)  # silent for less than the gap: still open
    assert pm.open_passages() == 1
    pm.close_idle(5.9 + 2.5)
    assert pm.counts["passages"][L] == 1 and pm.counts["judged"][L] == 1 and pm.open_passages() == 0


def test_one_agent_cannot_fill_a_window_others_feed(reference):
    rng = np.random.default_rng(5)
    pm = PassageMonitor(reference, agent_share=0.5)
    t = 0.0
    for k in range(20):  # a full window of healthy passages from many cars
        t = drive(pm, L, turn(-1.0, rng), f"car-{k}", t)
    for _ in range(40):  # one client replays straight passages under "left" under one id
        t = drive(pm, L, turn(0.0, rng), "flood", t)
    w = pm.steering[L]
    assert w.held["flood"] <= 0.5 * w.size + 1 and w.capped > 0


def test_episodes_split_where_the_game_time_restarts():
    from sncm import cil

    t = np.zeros((30, cil.N_TARGETS), dtype=np.float32)
    t[:, cil.GAME_TIME] = np.r_[np.arange(10) * 100.0, np.arange(20) * 100.0]
    t[:, cil.COMMAND] = 2
    t[:, cil.SPEED_KMH] = 18.0
    eps = episodes_from_targets(t)
    assert [len(e["steer"]) for e in eps] == [10, 20]
    assert eps[0]["speed"][0] == pytest.approx(5.0) and eps[0]["command"][0] == F


def test_systematic_under_turning_is_flagged_by_the_window_shift_test(reference):
    """Turns that all peak at 0.31 (the demonstrations: 0.35-0.45): each passage is inside the
    intervals (the margin), but the window's mean percentile is 0, below the bound."""
    rng = np.random.default_rng(6)
    pm = PassageMonitor(reference)
    t = 0.0
    for k in range(reference["min_passages"]):
        v = pm.verdicts()[L]
        assert v["state"] in ("no_verdict", "following")
        t = drive(pm, L, turn(-1.0, rng, peak=0.31), f"soft-{k}", t)
    v = pm.verdicts()[L]
    assert v["steering"]["flagged"] < reference["commands"]["left"]["alarm"]  # no single passage is unlike
    assert (
        v["steering"]["shifted"] and v["steering"]["mean_percentile"] < 0.2 and v["state"] == "not_followed"
    )
    pm.reset()
    for k in range(12):  # the same turns as the demonstrations: the mean percentile stays near 0.5
        t = drive(pm, L, turn(-1.0, rng, peak=rng.uniform(0.35, 0.45)), f"ok-{k}", t)
    v = pm.verdicts()[L]
    assert (
        not v["steering"]["shifted"]
        and v["state"] == "following"
        and 0.25 < v["steering"]["mean_percentile"] < 0.75
    )
