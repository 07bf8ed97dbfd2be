"""Driving in the network towns: the expert reaches its goals without traffic (a reduced set of
routes; ``benchmarks/bench_network_expert.py`` drives all of them), the same seed gives the same
frames, and the grid towns are built by the grid code as before."""

from __future__ import annotations

import numpy as np
import pytest

from sncm.simulator.lanes import LaneGraph
from sncm.simulator.roadmap import RoadMap
from sncm.simulator.routes import episode_routes, time_budget
from sncm.simulator.simulator import Simulator
from sncm.simulator.town import load_town


@pytest.mark.parametrize("town", ["curves01", "curves02"])
def test_expert_reaches_goals_without_traffic(town):
    sim = Simulator(town, render=False)
    routes = episode_routes(town, "navigation", 4, seed=7) + episode_routes(town, "one_turn", 2, seed=7)
    kinds = set()
    for i, ep in enumerate(routes):
        obs = sim.reset(seed=i, start=ep.start, goal=ep.goal)
        expert = sim.expert()
        while not obs.info.goal_reached and obs.info.time < time_budget(ep.length):
            obs = sim.step(expert(obs))
        info = obs.info
        assert info.goal_reached, (town, i, info.position)
        assert not any(info.collisions.values()) and info.infractions == {"opposite_lane": 0, "off_road": 0}
        assert all(e.mismatch is not True for e in info.junctions)  # the exit taken is the command's
        kinds |= {e.kind for e in info.junctions}
    assert kinds - {"corner"}  # it went through junctions, not just round bends


def _episode(sim: Simulator, seed: int, steps: int = 25):
    obs = sim.reset(seed=seed, n_vehicles=12, n_pedestrians=30, weather=6)
    expert = sim.expert()
    frames, states = [obs.frame], []
    for _ in range(steps):
        obs = sim.step(expert(obs))
        frames.append(obs.frame)
        states.append(
            (obs.info.position, obs.speed, sim.world.traffic.x.copy(), sim.world.pedestrians.xy.copy())
        )
    return np.stack(frames), states


def test_same_seed_same_frames_in_a_network_town():
    one, two = Simulator("curves02"), Simulator("curves02")
    f1, s1 = _episode(one, 3)
    f2, s2 = _episode(two, 3)
    assert np.array_equal(f1, f2)
    for (p, v, tx, px), (q, w, ux, qx) in zip(s1, s2, strict=True):
        assert p == q and v == w and np.array_equal(tx, ux) and np.array_equal(px, qx)
    f3, _ = _episode(one, 4, steps=3)
    assert not np.array_equal(f1[:4], f3)
    assert f1.std() > 10  # a picture, not a blank


def test_grid_towns_take_the_grid_code_as_before():
    for name, spawns, pieces in (("town01", 226, 138), ("town02", 102, 68)):
        town = load_town(name)
        assert type(town.lanes) is LaneGraph and type(town.roadmap) is RoadMap
        assert not hasattr(town.layout, "paths")
        assert len(town.spawn_points()) == spawns and len(town.lanes.pieces) == pieces
        assert int(town.roadmap.labels.max()) <= 6  # the four axis lane labels only
        for ep in episode_routes(name, "navigation", 5, seed=0):
            route = sim_route(town, ep)
            assert all(len(j.pieces) == 1 for j in route.junctions)  # one connector per passage


def sim_route(town, ep):
    from sncm.simulator.planner import plan_route

    return plan_route(town.lanes, ep.start, ep.goal)


def test_the_route_hint_is_the_heading_change_the_expert_drives_over_each_command():
    """``Route.stretch_heading_deg``: what a client that knows its route sends as the route hint; the
    expert following the route turns by it over each junction command's run (roundabouts included),
    within the ~15 deg its heading lags the route where a command begins and ends (the monitor's
    ``ReferenceConfig.hint_floor_deg`` of 25 deg covers that)."""
    from sncm.commands import Command

    sim = Simulator("curves01", render=False)
    checked = []
    for i, ep in enumerate(episode_routes("curves01", "navigation", 3, seed=11)):
        obs = sim.reset(seed=i, start=ep.start, goal=ep.goal)
        expert = sim.expert()
        run: list[tuple[float, float]] = []  # (hint, heading) over the current junction command
        while not obs.info.goal_reached and obs.info.time < time_budget(ep.length):
            world = sim.world
            if obs.command is not Command.FOLLOW_LANE:
                run.append((world.route.stretch_heading_deg(world.route_index), obs.info.heading))
            elif run:
                hints = {round(h, 6) for h, _ in run}
                driven = np.degrees(np.unwrap([hd for _, hd in run] + [obs.info.heading]))
                checked.append((hints, driven[-1] - driven[0]))
                run = []
            obs = sim.step(expert(obs))
    assert len(checked) >= 6
    for hints, driven in checked:
        assert len(hints) == 1  # one hint per command's run
        assert abs(next(iter(hints)) - driven) < 16.0, (hints, driven)
    assert max(abs(d) for _, d in checked) > 60  # turns among them, not only straight crossings
