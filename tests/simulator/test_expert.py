"""The expert completes random routes in both towns: without traffic with no collision and never off
the road; with CoRL2017's traffic at a stated rate. Also the noise it is recorded with."""

from __future__ import annotations

import numpy as np
import pytest

from sncm.simulator.expert import Expert, NoiseConfig, SteerNoise
from sncm.simulator.kinematics import Control
from sncm.simulator.routes import episode_routes, time_budget
from sncm.simulator.world import World

TRAFFIC = {"town01": (20, 50), "town02": (15, 50)}
# With CoRL2017 traffic the expert reached the goal without a collision on 50 of 50 benchmark routes
# (benchmarks/bench_simulator.py, 25 per town); the test asks for at least 5 of 6 per town so that one
# unlucky episode does not fail the suite.
MIN_TRAFFIC_SUCCESS = 5 / 6


def run(world: World, ep, seed: int, traffic=(0, 0)):
    world.reset(seed=seed, start=ep.start, goal=ep.goal, n_vehicles=traffic[0], n_pedestrians=traffic[1])
    expert = Expert(world)
    worst = {"off_road": 0.0, "opposite_lane": 0.0}
    info = world.info()
    for _ in range(int(time_budget(ep.length) / world.cfg.dt)):
        info = world.step(expert())
        for k in worst:
            worst[k] = max(worst[k], getattr(info, k))
        if info.goal_reached:
            break
    return info, worst


@pytest.mark.parametrize("town", ["town01", "town02"])
def test_expert_completes_routes_cleanly_without_traffic(town):
    world = World(town)
    episodes = episode_routes(town, "navigation", 5, seed=11) + episode_routes(town, "one_turn", 3, seed=12)
    for k, ep in enumerate(episodes):
        info, worst = run(world, ep, seed=k)
        assert info.goal_reached, (town, k, info.distance_to_goal)
        assert sum(info.collisions.values()) == 0
        assert worst == {"off_road": 0.0, "opposite_lane": 0.0}, (town, k)
        # every junction was left by the exit the command named
        assert all(e.mismatch in (False, None) for e in info.junctions)
        assert info.time < time_budget(ep.length) / 2  # about twice CoRL's 10 km/h


@pytest.mark.parametrize("town", ["town01", "town02"])
def test_expert_completes_routes_with_traffic(town):
    world = World(town)
    results = [
        run(world, ep, seed=100 + k, traffic=TRAFFIC[town])[0]
        for k, ep in enumerate(episode_routes(town, "navigation", 6, seed=21))
    ]
    success = np.mean([i.goal_reached and not sum(i.collisions.values()) for i in results])
    assert success >= MIN_TRAFFIC_SUCCESS


def test_noise_pulses_are_triangular_and_flagged():
    noise = SteerNoise(
        np.random.default_rng(0), NoiseConfig(rate=5.0, duration=(1.0, 1.0), amplitude=(0.3, 0.3))
    )
    clean = Control(0.1, 0.5, 0.0)
    values, flags = [], []
    for _ in range(40):
        out = noise(clean, speed=8.0)
        values.append(out.steer - clean.steer)
        flags.append(noise.active)
        assert (out.throttle, out.brake) == (0.5, 0.0)
    values, flags = np.array(values), np.array(flags)
    assert flags.any() and not flags.all()
    assert np.all(values[~flags] == 0.0)
    assert np.abs(values).max() == pytest.approx(0.3, abs=0.031)  # the peak of a 1 s pulse at 10 Hz
    assert noise(clean, speed=0.5).steer == clean.steer or noise.active  # no new pulse when slow


def test_cautious_preset_brakes_earlier_and_takes_junctions_slowly(monkeypatch):
    """The NoCrash recipe's demonstrator (``--expert cautious``): every junction of a route at <= 4.5
    m/s where the default expert crosses straight ones at cruise speed, and a target speed that
    already falls 10 m behind something on the route where the default one does not yet."""
    from sncm.simulator.expert import EXPERT_PRESETS, expert_preset, speed_profile

    default, cautious = EXPERT_PRESETS["default"], expert_preset("cautious")
    world = World("town01")
    crossed_fast = 0
    for ep in episode_routes("town01", "navigation", 4, seed=11):
        world.reset(seed=0, start=ep.start, goal=ep.goal)
        route = world.route
        slow, fast = speed_profile(route, cautious), speed_profile(route, default)
        assert (slow <= fast + 1e-9).all()
        in_junction = np.zeros(len(route.s), bool)
        for j in route.junctions:
            in_junction |= (route.s >= j.s_begin) & (route.s <= j.s_end)
        assert in_junction.any() and slow[in_junction].max() <= 4.5 + 1e-9
        crossed_fast += fast[in_junction].max() > 7.0  # the default crosses straight at cruise speed
    assert crossed_fast >= 1
    k = int(np.argmax(~in_junction & (fast >= default.cruise_speed - 1e-9)))  # a point at cruise speed
    targets = {}
    for name, cfg in (("default", default), ("cautious", cautious)):
        e = Expert(world, cfg)
        e._route, e._profile = route, speed_profile(route, cfg)
        monkeypatch.setattr(e, "_obstacle_gap", lambda route, k: 10.0)  # a car 13 m ahead (3 m kept free)
        monkeypatch.setattr(e, "_junction_stop", lambda route, k: np.inf)
        targets[name] = e._target_speed(route, k)
    assert targets["default"] == pytest.approx(default.cruise_speed)  # sqrt(2 * 4 * 10) > 7.5: no braking yet
    assert targets["cautious"] == pytest.approx(np.sqrt(2 * 2.0 * 10.0))  # 6.3 m/s: braking has begun
    with pytest.raises(ValueError, match="presets"):
        expert_preset("reckless")
