"""The driving agent: CIL's post-processing rules, each switchable, and the control it hands on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sncm.clients.agent import Action, DrivingAgent, PostProcessConfig, post_process
from sncm.commands import Command
from sncm.simulator.kinematics import Control

CIL = PostProcessConfig()


@pytest.mark.parametrize(
    "raw, speed, want",
    [
        ((0.1, 0.5, 0.05), 5.0, (0.1, 0.5, 0.0)),  # brake below 0.1 is noise
        ((0.1, 0.5, 0.3), 5.0, (0.1, 0.5, 0.0)),  # throttle exceeds brake: brake dropped
        ((0.1, 0.2, 0.3), 5.0, (0.1, 0.2, 0.3)),  # a real brake stays
        ((0.0, 0.8, 0.0), 10.5, (0.0, 0.0, 0.0)),  # above 10 m/s and not braking: no throttle
        ((0.0, 0.2, 0.6), 10.5, (0.0, 0.2, 0.6)),  # braking above the cap keeps the throttle (CIL)
        ((0.0, 0.8, 0.0), 9.9, (0.0, 0.8, 0.0)),
    ],
)
def test_cil_rules(raw, speed, want):
    assert post_process(Action(*raw), speed, CIL).as_tuple() == pytest.approx(want)


def test_each_rule_can_be_switched_off():
    raw = Action(0.0, 0.8, 0.05)
    assert post_process(raw, 20.0, PostProcessConfig.none()) == raw
    assert (
        post_process(Action(0.0, 0.5, 0.3), 1.0, PostProcessConfig(drop_brake_when_throttle=False)).brake
        == 0.3
    )
    assert post_process(raw, 20.0, PostProcessConfig(speed_cap=None)).throttle == 0.8
    assert post_process(Action(0.0, 0.8, 0.0), 20.0, PostProcessConfig(speed_cap=25.0)).throttle == 0.8
    assert post_process(Action(0.0, 0.0, 0.15), 1.0, PostProcessConfig(brake_threshold=0.2)).brake == 0.0
    with pytest.raises(ValueError, match="brake_threshold"):
        PostProcessConfig(brake_threshold=1.5)
    with pytest.raises(ValueError, match="speed_cap"):
        PostProcessConfig(speed_cap=0.0)


def test_actions_are_clipped_and_non_finite_values_made_safe():
    a = Action.clipped(-3.0, 2.0, -1.0)
    assert a.as_tuple() == (-1.0, 1.0, 0.0)
    b = Action.clipped(math.nan, math.inf, math.nan)
    assert b.as_tuple() == (0.0, 0.0, 1.0)


class Scripted:
    def __init__(self, action):
        self.action = action
        self.seen = []

    def act(self, frame, speed, command):
        self.seen.append((frame.shape, speed, command))
        return self.action


def test_agent_parses_the_command_and_returns_a_simulator_control():
    policy = Scripted((0.3, 0.6, 0.05))
    agent = DrivingAgent(policy)
    control = agent.sim_control(np.zeros((88, 200, 3), np.uint8), 4.0, "left")
    assert isinstance(control, Control)
    assert (control.steer, control.throttle, control.brake) == pytest.approx((0.3, 0.6, 0.0))
    assert policy.seen == [((88, 200, 3), 4.0, Command.LEFT)]
    assert agent.last_raw.brake == pytest.approx(0.05)
    agent.act(np.zeros((88, 200, 3), np.uint8), 1.0, 5)  # CIL code 5 = straight
    assert policy.seen[-1][2] is Command.STRAIGHT


@pytest.mark.parametrize(
    ("speed", "predicted", "want_throttle", "want_brake"),
    [
        (0.0, 6.0, 0.2 + 5.6 / 25, 0.0),  # stopped, the scene says move: restart (brake dropped)
        (1.5, 6.0, 0.2 + (5.6 - 1.5) / 25, 0.0),
        (0.0, 2.0, 0.2, 0.8),  # the head agrees the car should wait: unchanged
        (3.0, 6.0, 0.2, 0.8),  # already moving: unchanged
        (0.0, None, 0.2, 0.8),  # a bundle without the speed head: the rule cannot act
    ],
)
def test_avoid_stopping(speed, predicted, want_throttle, want_brake):
    out = post_process(Action(0.1, 0.2, 0.8), speed, PostProcessConfig(), predicted)
    assert math.isclose(out.throttle, want_throttle, abs_tol=1e-9) and out.brake == want_brake
    off = post_process(Action(0.1, 0.2, 0.8), speed, PostProcessConfig(avoid_stopping=False), predicted)
    assert (off.throttle, off.brake) == (0.2, 0.8)
    assert post_process(Action(0.1, 0.2, 0.8), speed, PostProcessConfig.none(), predicted).brake == 0.8
