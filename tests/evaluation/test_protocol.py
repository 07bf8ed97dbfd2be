"""The benchmark's episode sets: fixed per town and seed, identical across runs and processes,
shared by every weather, and each route fits its task."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from sncm.evaluation.protocol import (
    CONDITIONS,
    TRAFFIC,
    Protocol,
    build_episodes,
    pose_pairs,
    task_accepts,
    time_budget_s,
)
from sncm.simulator.planner import plan_route
from sncm.simulator.town import load_town

SMALL = Protocol(episodes=3)


def _ids_and_prints(protocol):
    return [(s.id, s.fingerprint()) for s in build_episodes(protocol)]


def test_episode_sets_are_fixed_and_identical_across_runs_and_processes():
    first = _ids_and_prints(SMALL)
    assert first == _ids_and_prints(SMALL)
    code = (
        "import json; from sncm.evaluation.protocol import Protocol, build_episodes; "
        "print(json.dumps([(s.id, s.fingerprint()) for s in build_episodes(Protocol(episodes=3))]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={"PYTHONHASHSEED": "123", "PATH": ""},
    )
    assert [tuple(x) for x in json.loads(out.stdout)] == first


def test_layout_of_the_default_protocol():
    specs = build_episodes(SMALL)
    n_weathers = sum(len(c.weathers) for c in CONDITIONS)  # 12
    assert len(specs) == 4 * n_weathers * 3
    assert len({s.id for s in specs}) == len(specs)
    assert {c.name: (c.town, c.weathers) for c in CONDITIONS} == {
        "training": ("town01", (1, 3, 6, 8)),
        "new_weather": ("town01", (4, 14)),
        "new_town": ("town02", (1, 3, 6, 8)),
        "new_town_weather": ("town02", (4, 14)),
    }
    assert Protocol().episodes == 25


def test_every_weather_and_condition_of_a_town_meets_the_same_episodes():
    specs = build_episodes(SMALL)
    key = lambda s: (s.start, s.goal, s.seed, s.n_vehicles, s.n_pedestrians, s.time_budget_s)  # noqa: E731
    for town in ("town01", "town02"):
        for task in ("straight", "navigation_dynamic"):
            groups = {}
            for s in specs:
                if s.town == town and s.task == task:
                    groups.setdefault((s.condition, s.weather), []).append(key(s))
            assert len(groups) == 6 and len({tuple(v) for v in groups.values()}) == 1


def test_another_seed_gives_other_episodes_and_more_episodes_extend_the_set():
    a = {(s.start, s.goal) for s in build_episodes(Protocol(episodes=3, conditions=("training",)))}
    b = {(s.start, s.goal) for s in build_episodes(Protocol(episodes=3, conditions=("training",), seed=1))}
    assert a != b
    town = load_town("town01")
    three = [(r.start_index, r.goal_index) for r in pose_pairs(town, "one_turn", 3, seed=0)]
    five = [(r.start_index, r.goal_index) for r in pose_pairs(town, "one_turn", 5, seed=0)]
    assert five[:3] == three  # --episodes shrinks the same list


def test_routes_fit_their_tasks_and_navigation_pairs_are_reused_with_traffic():
    specs = build_episodes(SMALL)
    for s in specs:
        town = load_town(s.town)
        sp = town.spawn_points()
        route = plan_route(town.lanes, sp[s.start], sp[s.goal])
        assert route.length == pytest.approx(s.route_length_m, abs=1e-3)
        assert task_accepts(s.task, route.n_turns, route.length) and route.n_turns == s.n_turns
        assert {"straight": route.n_turns == 0, "one_turn": route.n_turns == 1}.get(
            s.task, route.n_turns >= 2
        )
        assert s.time_budget_s == pytest.approx(route.length / (10 / 3.6) + 10, abs=1e-3)
        if s.task == "navigation_dynamic":
            assert (s.n_vehicles, s.n_pedestrians) == TRAFFIC[s.town]
        else:
            assert (s.n_vehicles, s.n_pedestrians) == (0, 0)
    nav = [(s.start, s.goal, s.seed) for s in specs if s.task == "navigation" and s.condition == "training"]
    dyn = [
        (s.start, s.goal, s.seed)
        for s in specs
        if s.task == "navigation_dynamic" and s.condition == "training"
    ]
    assert [p[:2] for p in nav] == [p[:2] for p in dyn]


def test_time_budget_is_the_route_at_10_kmh_plus_10_s():
    assert time_budget_s(0.0) == 10.0
    assert time_budget_s(100.0) == pytest.approx(46.0)
    assert time_budget_s(1000.0) == pytest.approx(370.0)


def test_bad_protocols_are_refused():
    for bad in (dict(tasks=("fly",)), dict(conditions=("mars",)), dict(episodes=0), dict(seed=-1)):
        with pytest.raises(ValueError):
            Protocol(**bad)
