"""Weather presets by CARLA id and name; episode routes chosen by task, deterministically."""

from __future__ import annotations

import pytest

from sncm.errors import InvalidInputError
from sncm.simulator.routes import TASKS, episode_routes, time_budget
from sncm.simulator.weather import PRESETS, TEST_WEATHERS, TRAIN_WEATHERS, get_weather, parse_weathers


def test_presets_carry_carla_ids_and_names():
    assert TRAIN_WEATHERS == (1, 3, 6, 8) and TEST_WEATHERS == (4, 14)
    assert get_weather(1).name == "Clear Noon" and get_weather("HardRainNoon").id == 6
    assert get_weather("soft rain sunset").id == 14 and get_weather("3").carla_name == "WetNoon"
    assert [w.split for w in (PRESETS[4], PRESETS[14])] == ["test", "test"]
    assert [w.id for w in parse_weathers("1, 8,4")] == [1, 8, 4]
    with pytest.raises(InvalidInputError, match="unknown weather 2"):
        get_weather(2)


@pytest.mark.parametrize("town", ["town01", "town02"])
@pytest.mark.parametrize("task", list(TASKS))
def test_episode_routes_fit_their_task_and_repeat(town, task):
    a = episode_routes(town, task, 8, seed=4)
    b = episode_routes(town, task, 8, seed=4)
    assert [(e.start_index, e.goal_index) for e in a] == [(e.start_index, e.goal_index) for e in b]
    spec = TASKS[task]
    for e in a:
        assert spec.min_turns <= e.n_turns <= spec.max_turns
        assert spec.min_length <= e.length <= spec.max_length
    assert len({(e.start_index, e.goal_index) for e in a}) == 8
    assert episode_routes(town, task, 3, seed=5) != a[:3]


def test_time_budget_is_corl2017s():
    assert time_budget(100.0) == pytest.approx(100.0 / (10 / 3.6) + 10.0)


def test_unknown_task_is_refused():
    with pytest.raises(InvalidInputError, match="unknown task"):
        episode_routes("town01", "roundabout", 1)
