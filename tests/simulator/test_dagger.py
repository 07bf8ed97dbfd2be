"""DAgger collection: the policy drives, every frame is labelled with the clean expert's control
in the state the policy reached, and the expert takes over when the policy strays or stalls."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from sncm import cil
from sncm.errors import InvalidInputError
from sncm.simulator.collect import CollectConfig, Takeover, TakeoverConfig, run_episode
from sncm.simulator.expert import Expert, NoiseConfig
from sncm.simulator.kinematics import Control
from sncm.simulator.simulator import Simulator
from sncm.simulator.world import WorldConfig

CFG = CollectConfig(
    town="town02",
    weathers=(1,),
    episodes=1,
    seed=5,
    n_vehicles=0,
    n_pedestrians=0,
    noise=NoiseConfig(rate=0.0),
    min_route_length=80.0,
    max_frames=220,
)
GO = Control(steer=0.0, throttle=0.6, brake=0.0)


def _replay_labels(config: CollectConfig, index: int, targets: np.ndarray) -> np.ndarray:
    """Drive the recorded applied controls again and return the expert's clean control at each frame."""
    sim = Simulator(config.town, world=WorldConfig(min_route_length=config.min_route_length))
    obs = sim.reset(seed=config.seed + index, n_vehicles=0, n_pedestrians=0, weather=config.weathers[0])
    expert = Expert(sim.world)
    labels = []
    for row in targets:
        c = expert(obs)
        labels.append((c.steer, c.throttle, c.brake))
        obs = sim.step(Control(*(float(v) for v in row[list(cil.NOISY_ACTION)])))
    return np.array(labels)


def test_the_labels_are_the_experts_in_the_states_the_policy_reached():
    drifting = lambda obs: Control(steer=0.03, throttle=0.5, brake=0.0)  # noqa: E731 - a slow drift
    res = run_episode(CFG, 0, policy=drifting)
    t = res.targets
    assert 0 < res.policy_frames < len(t) and res.takeovers >= 1
    applied, label = t[:, list(cil.NOISY_ACTION)], t[:, [cil.STEER, cil.GAS, cil.BRAKE]]
    by_policy = np.isclose(applied[:, 0], 0.03)
    assert by_policy.sum() == res.policy_frames
    # the expert corrects the drift: its label steers the other way on frames the policy drove
    assert (label[by_policy, 0] < 0.0).mean() > 0.5
    assert not t[:, cil.NOISE_FLAG].any()
    np.testing.assert_allclose(_replay_labels(CFG, 0, t), label, atol=1e-5)


def test_the_expert_takes_over_when_the_policy_strays_and_the_episode_goes_on():
    hard_left = lambda obs: Control(steer=-1.0, throttle=0.5, brake=0.0)  # noqa: E731
    res = run_episode(CFG, 0, policy=hard_left)
    expert_only = run_episode(CFG, 0)
    assert res.takeovers >= 3
    # the expert drove most of the way: the car still made progress along its route
    assert res.targets[-1, cil.POSITION_X] != res.targets[0, cil.POSITION_X] or (
        res.targets[-1, cil.POSITION_Y] != res.targets[0, cil.POSITION_Y]
    )
    assert len(res.targets) >= min(len(expert_only.targets), CFG.max_frames) * 0.5


def test_a_policy_that_stands_still_is_taken_over_after_the_stall_time():
    cfg = TakeoverConfig(stall_seconds=1.0, seconds=2.0)
    tk = Takeover(cfg, dt=0.1)
    steps = [tk.expert_drives(0.0, 0.0, speed=0.0, expert=GO) for _ in range(40)]
    first = steps.index(True)
    assert first == 9  # the 10th stopped step reaches 1.0 s
    assert steps[first : first + 20] == [True] * 20 and tk.count >= 1
    # braking expert (waiting at a junction): a stopped car is not a stall
    tk2 = Takeover(cfg, dt=0.1)
    wait = Control(steer=0.0, throttle=0.0, brake=0.5)
    assert not any(tk2.expert_drives(0.0, 0.0, speed=0.0, expert=wait) for _ in range(50))


def test_deviation_and_sidewalk_trigger_a_take_over_that_hands_back():
    tk = Takeover(TakeoverConfig(deviation=1.0, seconds=0.5), dt=0.1)
    assert not tk.expert_drives(0.9, 0.0, 5.0, GO)
    assert [tk.expert_drives(1.1, 0.0, 5.0, GO) for _ in range(5)] == [True] * 5
    assert not tk.expert_drives(0.2, 0.0, 5.0, GO)  # handed back
    assert tk.expert_drives(0.0, 0.5, 5.0, GO) and tk.count == 2


@pytest.mark.parametrize("field", ["deviation", "off_road", "stall_seconds", "seconds"])
def test_takeover_settings_must_be_positive(field):
    with pytest.raises(InvalidInputError, match=field):
        TakeoverConfig(**{field: 0.0})


def test_a_bundle_drives_through_the_real_runner(tiny_bundle):
    cfg = CollectConfig(**{**CFG.__dict__, "policy": tiny_bundle, "max_frames": 60})
    res = run_episode(cfg, 0)
    assert res.policy_frames > 0 and len(res.targets) > 0
    driven = np.isfinite(res.targets[:, list(cil.NOISY_ACTION)]).all()
    assert driven


def test_the_cli_refuses_a_folder_that_is_not_a_bundle(tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "sncm.simulator.cli",
            "collect",
            "--policy",
            str(tmp_path),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "not a bundle folder" in r.stderr and "Traceback" not in r.stderr
