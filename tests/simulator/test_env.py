"""The gymnasium wrapper passes gymnasium's own checker and runs an episode."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sncm.simulator.env import DrivingEnv
from sncm.simulator.routes import episode_routes


@pytest.fixture(scope="module")
def env():
    return DrivingEnv("town02", weather=4)


def test_gymnasium_checker(env):
    check_env(env, skip_render_check=True)


def test_driving_towards_the_goal_is_rewarded_and_reaching_it_terminates(env):
    ep = episode_routes("town02", "straight", 1, seed=0)[0]
    obs, info = env.reset(seed=3, options={"start": ep.start, "goal": ep.goal})
    assert obs["image"].shape == (88, 200, 3) and obs["command"] in range(4)
    expert = env.sim.expert()
    total, done = 0.0, False
    for _ in range(600):
        obs, reward, terminated, truncated, info = env.step(expert().as_array())
        total += reward
        done = terminated or truncated
        if done:
            break
    assert terminated and info["goal_reached"]
    assert total == pytest.approx(ep.length - info["route_remaining"], abs=1.0)


def test_standing_still_is_truncated_at_the_time_budget(env):
    obs, info = env.reset(seed=1)
    truncated = False
    for _ in range(int(info["route_length"] / (10 / 3.6) / 0.1) + 150):
        obs, reward, terminated, truncated, info = env.step(np.array([0.0, 0.0, 1.0], dtype=np.float32))
        assert reward == 0.0 and not terminated
        if truncated:
            break
    assert truncated


def test_unknown_reset_option_is_refused(env):
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"town": "town01"})
