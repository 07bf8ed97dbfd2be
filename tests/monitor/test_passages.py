"""The passage statistic, its reference from demonstrations, and the verdicts built on them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sncm.commands import Command
from sncm.monitor import (
    MonitorReference,
    PassageMonitor,
    PassageRules,
    ReferenceConfig,
    build_reference,
    peaks,
    yaw_step,
    yaw_steps,
)
from sncm.monitor.demonstrations import episodes_from_targets
from sncm.monitor.reference import in_holes, yaw_holes
from sncm.stats import alarm_count, binom_tail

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
def reference() -> MonitorReference:
    return build_reference(demo_episodes(300), PassageRules(), ReferenceConfig())


def legacy(reference: MonitorReference, commands=None, **drop) -> MonitorReference:
    """``reference`` as a manifest-format-3 one (no format key) without the fields in ``drop``
    (rules=[...], config=[...]) and with ``commands(name, dict) -> dict`` applied: upgraded on load."""
    raw = reference.to_json()
    raw.pop("format")
    raw.pop("vehicle_source")
    for part, keys in drop.items():
        raw[part] = {k: v for k, v in raw[part].items() if k not in keys}
    if commands is not None:
        raw["commands"] = {k: commands(k, v) for k, v in raw["commands"].items()}
    return MonitorReference.model_validate(raw)


def test_peaks_are_the_running_mean_extremes():
    s = np.array([0, 0, -0.5, -0.5, -0.5, 0, 0.2, 0.2, 0.2, 0.2, 0.2, 0])
    left, right = peaks(s, 3)
    assert left == pytest.approx(0.5) and right == pytest.approx(0.2)
    assert peaks(np.zeros(20), 5) == (0.0, 0.0)


def test_reference_intervals_separate_turning_from_going_straight(reference):
    left = reference.to_json()["commands"]["left"]
    assert left["bounds"]["peak_left"][0] > 0.2  # a left passage must turn left this much
    assert left["bounds"]["peak_right"][1] < 0.15
    straight = reference.to_json()["commands"]["straight"]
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
    for k in range(reference.min_passages):
        t = drive(pm, L, turn(-1.0, rng), f"car-{k}", t)
    v = pm.verdicts()[L].to_dict()
    assert v["state"] == "following" and v["steering"]["flagged"] == 0
    alarm = reference.to_json()["commands"]["left"]["alarm"]
    k = 0
    while pm.verdicts()[L].state == "following":
        t = drive(pm, L, turn(0.0, rng), f"blind-{k}", t)  # the junction driven straight under "left"
        k += 1
    # the heading shift test sees the window's turns end short before the alarm count is reached
    v = pm.verdicts()[L].to_dict()
    assert v["state"] == "not_followed" and 1 <= k <= alarm and v["steering"]["turns_short"]
    assert pm.verdicts()[R].state == "no_verdict"  # nothing seen of right yet
    # without the shift tests: the alarm count of unlike passages, exactly
    bare = reference.model_copy(
        update={"config": replace(reference.config, shift_yaw_share=0.0, shift_bound=0.0)}
    )
    pm = PassageMonitor(bare)
    for k in range(reference.min_passages):
        t = drive(pm, L, turn(-1.0, rng), f"car2-{k}", t)
    for k in range(alarm):
        assert pm.verdicts()[L].state == "following"
        t = drive(pm, L, turn(0.0, rng), f"blind2-{k}", t)
    assert pm.verdicts()[L].state == "not_followed"


def test_no_verdict_until_enough_passages_and_uncalibrated_without_a_reference(reference):
    rng = np.random.default_rng(2)
    pm = PassageMonitor(reference)
    drive(pm, R, turn(1.0, rng), "a", 0.0)
    v = pm.verdicts()[R].to_dict()
    assert v["state"] == "no_verdict" and v["steering"]["passages"] == 1 and v["steering"]["needed"] == 8
    bare = PassageMonitor(None)
    for k in range(12):
        drive(bare, R, turn(0.0, rng), f"x{k}", 10.0 * k)
    assert {v.state for v in bare.verdicts()} == {"uncalibrated"}


def test_frozen_and_stalled_passages_feed_the_input_verdict(reference):
    rng = np.random.default_rng(3)
    pm = PassageMonitor(reference)
    t = 0.0
    for k in range(12):  # frozen camera: every frame after the first repeats
        for i, s in enumerate(turn(-1.0, rng)):
            pm.feed(L, float(s), 5.0, f"f{k}", i > 0, t)
            t += 0.1
        pm.feed(F, 0.0, 5.0, f"f{k}", False, t)
    v = pm.verdicts()[L].to_dict()
    assert v["steering"]["passages"] == 0  # no frame was left to judge the steering on
    assert v["interrupted"]["flagged"] >= reference.to_json()["commands"]["left"]["interrupted_alarm"]
    assert v["state"] == "not_followed"
    pm.reset()
    for k in range(12):  # stalled: 15 s standing still in each passage, then a normal turn
        for _ in range(150):
            pm.feed(R, 0.0, 0.0, f"s{k}", False, t)
            t += 0.1
        t = drive(pm, R, turn(1.0, rng), f"s{k}", t)
    v = pm.verdicts()[R].to_dict()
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


def test_systematic_under_turning_is_flagged_by_the_window_shift_test():
    """Turns that all peak at 0.31 (the demonstrations: 0.35-0.45): each passage is inside the
    intervals (the margin), but the window's mean percentile is 0, below the bound. (The peak test is
    off by default; the heading shift test, off here, has its own test.)"""
    reference = build_reference(
        demo_episodes(300), PassageRules(), ReferenceConfig(shift_bound=0.2, shift_yaw_share=0.0)
    )
    rng = np.random.default_rng(6)
    pm = PassageMonitor(reference)
    t = 0.0
    for k in range(reference.min_passages):
        v = pm.verdicts()[L].to_dict()
        assert v["state"] in ("no_verdict", "following")
        t = drive(pm, L, turn(-1.0, rng, peak=0.31), f"soft-{k}", t)
    v = pm.verdicts()[L].to_dict()
    assert (
        v["steering"]["flagged"] < reference.to_json()["commands"]["left"]["alarm"]
    )  # no single passage is unlike
    assert (
        v["steering"]["shifted"] and v["steering"]["mean_percentile"] < 0.2 and v["state"] == "not_followed"
    )
    pm.reset()
    for k in range(12):  # the same turns as the demonstrations: the mean percentile stays near 0.5
        t = drive(pm, L, turn(-1.0, rng, peak=rng.uniform(0.35, 0.45)), f"ok-{k}", t)
    v = pm.verdicts()[L].to_dict()
    assert (
        not v["steering"]["shifted"]
        and v["state"] == "following"
        and 0.25 < v["steering"]["mean_percentile"] < 0.75
    )


# -- the implied heading change ----------------------------------------------------------------------
def test_yaw_step_is_the_simulators_heading_change():
    """The monitor's kinematic bicycle is the embedded simulator's: same heading after each step."""
    import math

    from sncm.simulator.kinematics import DT, VehicleParams, VehicleState, advance, steer_to_angle

    rules, params = PassageRules(), VehicleParams()
    assert (rules.wheelbase, rules.max_steer_deg, rules.frame_s) == pytest.approx(
        (params.wheelbase, math.degrees(params.max_steer_angle), DT)
    )
    for steer in (-1.0, -0.37, -0.02, 0.0, 0.11, 0.6, 1.0, 1.7):
        for v in (0.0, 0.4, 5.0, 11.0):
            s0 = VehicleState(0.0, 0.0, 0.3, v, 0.0)
            s1 = advance(s0, steer_to_angle(steer, params), 0.0, DT, params.wheelbase)
            assert yaw_step(steer, v, rules) == pytest.approx(math.degrees(s1.heading - 0.3), abs=1e-9)
            assert yaw_steps(np.array([steer]), np.array([v]), rules)[0] == pytest.approx(
                yaw_step(steer, v, rules)
            )
    assert yaw_step(-0.4, 5.0, rules) > 0 > yaw_step(0.4, 5.0, rules)  # steer < 0 = left = heading up


def test_implied_heading_is_the_recorded_heading_of_expert_episodes(tmp_path):
    """Recorded demonstrations (the simulator's expert, with injected noise): the applied steer and
    the speed integrated give each episode's heading change as its recorded orientation does."""
    from sncm import cil
    from sncm.monitor.demonstrations import read_demonstrations
    from sncm.simulator.collect import CollectConfig, collect

    collect(CollectConfig(episodes=2, seed=3, max_frames=400), tmp_path, progress=False)
    t = read_demonstrations(tmp_path).targets
    turned = 0
    for ep, part in zip(
        episodes_from_targets(t),
        np.split(np.arange(len(t)), np.flatnonzero(np.abs(np.diff(t[:, cil.GAME_TIME]) - 100) > 50) + 1),
        strict=True,
    ):
        h = np.unwrap(np.arctan2(t[part, cil.ORIENT_Y], t[part, cil.ORIENT_X]))
        true = np.degrees(h[-1] - h[0])
        implied = yaw_steps(ep["applied"][:-1], ep["speed"][:-1], PassageRules()).sum()
        assert implied == pytest.approx(true, abs=3.0)
        turned += abs(true) > 45
    assert turned >= 1  # the episodes hold at least one turn, so the check is not about straight roads


def straight_with_bias(bias: float, rng, frames: int = 60) -> np.ndarray:
    return bias + rng.normal(0, 0.01, frames)


def test_a_crossing_driven_with_a_steady_bias_is_unlike_by_its_heading_alone(reference):
    """A straight crossing steered 0.04 to the right throughout: its peaks are inside the
    demonstrations' intervals, its heading change (about -15 deg) is not; without the heading
    change in the reference (an older bundle) the same traffic is following."""
    b = reference.to_json()["commands"]["straight"]["bounds"]
    assert b["yaw_deg"][1] - b["yaw_deg"][0] < 30  # straight crossings keep their heading
    rng = np.random.default_rng(7)
    biased = [straight_with_bias(0.04, rng) for _ in range(12)]
    assert all(peaks(s, 5)[1] < b["peak_right"][1] for s in biased)
    assert all(yaw_steps(s, np.full(len(s), 5.0), PassageRules()).sum() < b["yaw_deg"][0] for s in biased)
    old = reference.to_json()
    old["commands"]["straight"]["bounds"] = {k: v for k, v in b.items() if k != "yaw_deg"}
    old = MonitorReference.model_validate(old)
    for ref, state in ((reference, "not_followed"), (old, "following")):
        pm = PassageMonitor(ref)
        t = 0.0
        for k, s in enumerate(biased):
            t = drive(pm, S, s, f"car-{k}", t)
        assert pm.verdicts()[S].state == state
    pm = PassageMonitor(reference)  # unbiased crossings: following
    t = 0.0
    for k in range(12):
        t = drive(pm, S, straight_with_bias(0.0, rng), f"ok-{k}", t)
    assert pm.verdicts()[S].state == "following"


def test_a_reference_without_the_heading_change_judges_the_peaks_only():
    ref = build_reference(demo_episodes(60), PassageRules(), ReferenceConfig(heading=False)).to_json()
    assert all(
        set(c["bounds"]) == {"peak_left", "peak_right"} for c in ref["commands"].values() if c["bounds"]
    )
    assert set(
        build_reference(demo_episodes(60), PassageRules(), ReferenceConfig()).to_json()["commands"]["left"][
            "bounds"
        ]
    ) == {
        "peak_left",
        "peak_right",
        "yaw_deg",
    }


def test_turns_that_end_short_are_flagged_by_the_heading_shift_test(reference):
    """Left turns with the demonstrations' peak but a shorter arc: each passage's heading change is
    inside the widened interval, the window's mean is short of the demonstrations' mean by more
    than shift_yaw_share of it; the demonstrations' own turns are not."""
    rng = np.random.default_rng(8)
    ref_left = reference.to_json()["commands"]["left"]
    t = np.linspace(0, 1, 60)

    def short_turn() -> np.ndarray:
        return -0.4 * np.exp(-(((t - 0.6) / (0.12 * 0.65)) ** 2)) + rng.normal(0, 0.01, 60)

    turns = [short_turn() for _ in range(10)]
    yaws = [yaw_steps(s, np.full(60, 5.0), PassageRules()).sum() for s in turns]
    lo, hi = ref_left["bounds"]["yaw_deg"]
    assert all(lo < y < hi for y in yaws)  # no single passage is unlike by its heading
    assert np.mean(yaws) < ref_left["turn_yaw_mean"] * (1 - ReferenceConfig().shift_yaw_share)
    pm = PassageMonitor(reference)
    clock = 0.0
    for k, s in enumerate(turns):
        clock = drive(pm, L, s, f"short-{k}", clock)
    v = pm.verdicts()[L].steering.to_dict()
    assert v["flagged"] < ref_left["alarm"] and v["turns_short"] and v["state"] == "not_followed"
    assert v["mean_turn_deg"] == pytest.approx(np.mean(yaws), abs=0.01)
    pm = PassageMonitor(reference)
    for k in range(10):
        clock = drive(pm, L, turn(-1.0, rng, peak=rng.uniform(0.35, 0.45)), f"ok-{k}", clock)
    v = pm.verdicts()[L].steering.to_dict()
    assert not v["turns_short"] and v["state"] == "following"
    off = reference.model_copy(
        update={"config": replace(reference.config, shift_yaw_share=0.0)}
    )  # switched off
    pm = PassageMonitor(off)
    for k, s in enumerate(turns):
        clock = drive(pm, L, s, f"short-{k}", clock)
    assert not pm.verdicts()[L].steering.turns_short


def test_a_wobbling_straight_crossing_is_judged_on_its_heading():
    """Straight is judged on the heading change alone (``heading_only``): a crossing steered
    +-0.3 back and forth keeps its heading and is followed; judged on its peaks too, it is not."""
    rng = np.random.default_rng(9)
    wobble = [0.3 * np.sin(np.linspace(0, 4 * np.pi, 60)) + rng.normal(0, 0.01, 60) for _ in range(12)]
    assert all(abs(yaw_steps(w, np.full(60, 5.0), PassageRules()).sum()) < 3 for w in wobble)
    states = {}
    for name, cfg in (("heading", ReferenceConfig()), ("peaks too", ReferenceConfig(heading_only=()))):
        ref = build_reference(demo_episodes(300), PassageRules(), cfg)
        assert ref.commands["straight"].judged_on == (
            ["yaw_deg"] if name == "heading" else ["peak_left", "peak_right", "yaw_deg"]
        )
        pm = PassageMonitor(ref)
        t = 0.0
        for k, w in enumerate(wobble):
            t = drive(pm, S, w, f"w{k}", t)
        states[name] = pm.verdicts()[S].state
    assert states == {"heading": "following", "peaks too": "not_followed"}


def test_a_turn_that_ends_stuck_at_the_exit_is_interrupted_once_the_next_passage_closes(reference):
    """The turn steers like a demonstration; right after it (follow_lane) the car stands still for
    12 s from its 5th frame: the turn's passage is *stuck after*, entered when the next one closes."""
    rng = np.random.default_rng(10)
    pm = PassageMonitor(reference)
    t = 0.0
    alarm = reference.to_json()["commands"]["left"]["interrupted_alarm"]
    for k in range(max(alarm, reference.min_passages)):
        a = f"stuck-{k}"
        for s in turn(-1.0, rng):
            pm.feed(L, float(s), 5.0, a, False, t)
            t += 0.1
        assert pm.verdicts()[L].interrupted.passages == k  # waits for the next passage
        for i in range(125):
            pm.feed(F, 0.0, 5.0 if i < 5 else 0.0, a, False, t)
            t += 0.1
        t += 3.0  # silence: the follow_lane passage closes, and the turn's with it
        pm.close_idle(t)
        assert pm.verdicts()[L].interrupted.passages == k + 1
    v = pm.verdicts()[L].to_dict()
    assert (
        v["steering"]["flagged"] == 0
        and v["interrupted"]["flagged"] >= alarm
        and v["state"] == "not_followed"
    )
    assert pm.counts["stuck_after"][L] == pm.verdicts()[L].interrupted.flagged
    # a car that stops later in the next passage (a red light a minute on) is not the junction's fault
    pm = PassageMonitor(reference)
    for k in range(10):
        a = f"late-{k}"
        for s in turn(-1.0, rng):
            pm.feed(L, float(s), 5.0, a, False, t)
            t += 0.1
        for i in range(200):
            pm.feed(F, 0.0, 5.0 if i < 60 else 0.0, a, False, t)
            t += 0.1
        t += 3.0
        pm.close_idle(t)
    assert pm.counts["stuck_after"][L] == 0 and pm.verdicts()[L].state == "following"


def corner(direction: float, rng, frames: int = 60, degrees: float = 90.0, speed: float = 5.0) -> np.ndarray:
    """A follow_lane bend of ``degrees`` (> 0 left): the turn shape, scaled to that heading change."""
    s = turn(-direction, rng, frames, peak=0.4)
    return s * degrees / abs(yaw_steps(s, np.full(frames, speed), PassageRules()).sum())


def corner_episodes(n: int, seed: int = 0) -> list[dict]:
    """follow_lane passages that are bends (about +-90 deg) or lanes (about 0), with straight
    crossings between them."""
    rng = np.random.default_rng(seed)
    eps = []
    for e in range(n):
        bend = corner(1.0 if e % 2 else -1.0, rng, degrees=rng.uniform(85, 95))
        lane = rng.normal(0, 0.01, 40)
        steer = np.concatenate([lane, bend, lane, straight_with_bias(0.0, rng), rng.normal(0, 0.01, 80)])
        command = np.array([F] * (80 + len(bend)) + [S] * 60 + [F] * 80)
        eps.append({"command": command, "steer": steer, "speed": np.full(len(steer), 5.0)})
    return eps


def test_a_bend_left_part_of_the_way_round_falls_in_a_heading_hole():
    """follow_lane turns ~0 or ~90 deg in the demonstrations, never in between: the band between is a
    hole, so bends abandoned at ~45 deg (the car off the road in the bend) are unlike, whole bends
    are not, and a reference without holes (before them) lets the abandoned bends through."""
    ref = build_reference(corner_episodes(120), PassageRules(), ReferenceConfig())
    holes = ref.commands["follow_lane"].yaw_holes
    assert len(holes) == 2 and all(not c.yaw_holes for n, c in ref.commands.items() if n != "follow_lane")
    (neg_lo, neg_hi), (lo, hi) = sorted(holes)
    assert -85 < neg_lo < neg_hi < -5 and 5 < lo < 20 and 70 < hi < 85  # widened inwards by yaw_margin
    assert in_holes(np.array([45.0, -45.0, 0.0, 90.0]), holes).tolist() == [True, True, False, False]
    assert ref.commands["follow_lane"].alarm is not None
    assert yaw_holes([0.0, 1.0, 2.0], ReferenceConfig()) == []
    assert yaw_holes([0.0, 90.0], ReferenceConfig(hole_width=0.0)) == []  # off

    def feed(pm, degrees: float, k: int, t: float) -> float:
        rng = np.random.default_rng(100 + k)
        steer = np.concatenate([rng.normal(0, 0.01, 40), corner(1.0, rng, degrees=degrees)])
        for s in steer:
            pm.feed(F, float(s), 5.0, f"car-{k}", False, t)
            t += 0.1
        return t + 5.0  # silent: the passage closes after the gap

    old = legacy(ref, commands=lambda k, v: {**v, "yaw_holes": []})
    for r, degrees, state in (
        (ref, 45.0, "not_followed"),
        (ref, 90.0, "following"),
        (old, 45.0, "following"),
    ):
        pm, t = PassageMonitor(r), 0.0
        for k in range(12):
            t = feed(pm, degrees, k, t)
            pm.close_idle(t)
        assert pm.verdicts()[F].state == state, (degrees, state)


def test_one_stop_is_counted_once_however_many_passages_it_spans(reference):
    """A car that crashes and stands for 3 minutes is one stop: the passage it began in is stalled;
    the 60-s pieces after it (cut at max_frames, or a command change while standing) are *carried*
    and count neither as stalled nor as unfinished. A reference from before the rule counted each."""
    rules = PassageRules()
    assert rules.one_stop_once and reference.rules.one_stop_once

    def crash_and_stand(pm: PassageMonitor, agent: str, t: float, cmd: int = S) -> float:
        for _i in range(40):  # moving, then a wall: 3 minutes standing under one command
            pm.feed(cmd, 0.0, 5.0, agent, False, t)
            t += 0.1
        for _ in range(3 * rules.max_frames):
            pm.feed(cmd, 0.0, 0.0, agent, False, t)
            t += 0.1
        return t + 5.0  # the episode ends: silence

    pm, t = PassageMonitor(reference), 0.0
    t = crash_and_stand(pm, "car", t)
    pm.close_idle(t)
    assert pm.counts["passages"][S] == 4 and pm.counts["stalled"][S] == 1
    assert pm.counts["unfinished"][S] == 0  # the last piece ended in silence, but inside the same stop
    assert pm.interrupted[S].flagged == 1
    carried = [j for j in pm.recent if j.carried]
    assert len(carried) == 3 and not any(j.interrupted for j in carried)
    # the same traffic with a reference from before the rule: each piece counted
    old = legacy(reference, rules=["one_stop_once"])
    assert not old.rules.one_stop_once  # upgraded: a reference from before the rule counted every piece
    pm_old = PassageMonitor(old)
    crash_and_stand(pm_old, "car", 0.0)
    pm_old.close_idle(1e6)
    # (three 600-frame pieces stalled, the 40-frame rest unfinished)
    assert pm_old.counts["stalled"][S] == 3 and pm_old.interrupted[S].flagged == 4
    # a car that moves off and stops again has made a second stop
    pm, t = PassageMonitor(reference), 0.0
    for _ in range(2):
        for _i in range(40):
            pm.feed(F, 0.0, 5.0, "car", False, t)
            t += 0.1
        for _ in range(rules.max_frames):
            pm.feed(F, 0.0, 0.0, "car", False, t)
            t += 0.1
    pm.close_idle(t + 5.0)
    assert pm.counts["stalled"][F] == 2
    # a stop carried across a command change: the turn it began in counts, the follow_lane after it not
    pm, t = PassageMonitor(reference), 0.0
    for _i in range(30):
        pm.feed(L, -0.3, 5.0, "car", False, t)
        t += 0.1
    for _ in range(150):
        pm.feed(L, 0.0, 0.0, "car", False, t)
        t += 0.1
    for _ in range(150):  # the planner's command moves on while the car stands
        pm.feed(F, 0.0, 0.0, "car", False, t)
        t += 0.1
    pm.close_idle(t + 5.0)
    assert pm.counts["stalled"][L] == 1 and pm.counts["stalled"][F] == 0 and pm.counts["stuck_after"][L] == 0


def test_the_combined_signal_flags_a_command_driven_wrong_and_crashed_in_turns(reference):
    """Left passages driven straight (unlike) and others stuck in a wall (interrupted), never enough
    of either alone in the window for its alarm: the combined signal (unlike or interrupted) reaches its
    own alarm count, calibrated on the demonstrations' out-of-sample rate of either."""
    c = reference.to_json()["commands"]["left"]
    assert c["combined_alarm"] is not None and c["combined_of"] > 0
    k_steer, k_stop, k_either = c["alarm"], c["interrupted_alarm"], c["combined_alarm"]
    n = max(k_steer, k_stop) - 1  # of each kind: one short of its own alarm (below)
    assert (k_steer - 1) + (k_stop - 1) >= k_either, (k_steer, k_stop, k_either)
    rng = np.random.default_rng(11)
    t = 0.0
    pms = {"new": PassageMonitor(reference)}
    old = legacy(
        reference,
        config=["combined"],
        commands=lambda k, v: {x: y for x, y in v.items() if not x.startswith("combined")},
    )
    pms["old"] = PassageMonitor(old)
    for pm in pms.values():
        t = 0.0
        for k in range(12):  # healthy first: a full verdict
            t = drive(pm, L, turn(-1.0, rng), f"ok-{k}", t)
        for k in range(min(n, k_steer - 1)):
            t = drive(pm, L, turn(0.0, rng), f"straight-{k}", t)
        for k in range(min(n, k_stop - 1)):
            a = f"wall-{k}"
            for s in turn(-1.0, rng):  # turned as the demonstrations do, then stuck before the exit
                pm.feed(L, float(s), 5.0, a, False, t)
                t += 0.1
            for _ in range(120):
                pm.feed(L, 0.0, 0.0, a, False, t)
                t += 0.1
            t += 5.0  # removed mid-junction
            pm.close_idle(t)
    v_new, v_old = pms["new"].verdicts()[L].to_dict(), pms["old"].verdicts()[L].to_dict()
    for v in (v_new, v_old):
        assert v["steering"]["flagged"] < k_steer and v["interrupted"]["flagged"] < k_stop
    assert v_new["combined"]["flagged"] >= k_either and v_new["state"] == "not_followed"
    assert v_old["combined"]["state"] == "uncalibrated" and v_old["state"] == "following"


def test_float_timestamps_at_the_frame_period_judge_as_frames_without_them(reference):
    """Timestamps stepping 0.1 s as floats (not exact in binary) weight each frame by about 1: a
    passage of exactly min_frames moving frames is judged with them as without them, at 10 Hz and at
    20 Hz (twice the frames, half the weight)."""
    n = reference.rules.min_frames
    steer = -0.3
    out = {}
    for label, hz, stamped in (("untimed", 10, False), ("10 Hz", 10, True), ("20 Hz", 20, True)):
        pm = PassageMonitor(reference)
        t = 0.0
        for _ in range(n if hz == 10 else 2 * n - 1):  # exactly n frame periods (an agent's first counts one)
            pm.feed(L, steer, 5.0, "car", False, t, t if stamped else None)
            t += 1.0 / hz
        pm.feed(F, 0.0, 5.0, "car", False, t, t if stamped else None)
        pm.close_idle(t + 10)
        left = [j for j in pm.recent if j.command == L]
        out[label] = (left[0].kind, round(left[0].features[2], 1) if left[0].features else None)
    assert out["untimed"][0] == out["10 Hz"][0] == out["20 Hz"][0] == "judged"
    assert out["untimed"][1] == pytest.approx(out["10 Hz"][1], abs=0.2) and out["20 Hz"][1] is not None
