"""The second vehicle, the 20 Hz control rate and uneven frame intervals; what the recorder says
about them in the files it writes."""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest

from sncm import cil
from sncm.errors import InvalidInputError
from sncm.simulator.collect import CollectConfig, collect
from sncm.simulator.kinematics import VEHICLES, turn_radius, vehicle_params
from sncm.simulator.routes import episode_routes, time_budget
from sncm.simulator.simulator import Simulator
from sncm.simulator.world import WorldConfig


def test_van_preset_and_its_tightest_circle():
    van = vehicle_params("van")
    assert van.wheelbase == 3.3 and math.isclose(math.degrees(van.max_steer_angle), 30.0)
    assert WorldConfig(vehicle="van").vehicle == van
    assert turn_radius(van.max_steer_angle, van.wheelbase) == pytest.approx(5.95, abs=0.01)
    assert turn_radius(VEHICLES["car"].max_steer_angle) == pytest.approx(4.1, abs=0.05)
    with pytest.raises(InvalidInputError, match="unknown vehicle"):
        vehicle_params("truck")
    with pytest.raises(ValueError, match="dt_jitter"):
        WorldConfig(dt_jitter=1.5)


def test_20_hz_steps_and_jitter_are_reproducible():
    fixed = Simulator("curves02", render=False, dt=0.05)
    obs = fixed.reset(seed=1)
    times = [obs.info["time"]]
    for _ in range(20):
        times.append(fixed.step([0.0, 0.5, 0.0]).info["time"])
    assert np.allclose(np.diff(times), 0.05)

    def jittered(seed: int) -> np.ndarray:
        sim = Simulator("curves02", render=False, world=WorldConfig(dt=0.05, dt_jitter=0.3))
        obs = sim.reset(seed=seed)
        t = [obs.info["time"]]
        for _ in range(40):
            t.append(sim.step([0.0, 0.5, 0.0]).info["time"])
        return np.diff(t)

    d = jittered(1)
    assert d.min() >= 0.035 - 1e-12 and d.max() <= 0.065 + 1e-12 and d.std() > 0.005
    assert np.array_equal(d, jittered(1)) and not np.array_equal(d, jittered(2))
    start = Simulator("curves02", render=False).reset(seed=1).info.position
    assert (
        Simulator("curves02", render=False, world=WorldConfig(dt_jitter=0.3)).reset(seed=1).info.position
        == start
    )


def test_expert_drives_the_van_at_20_hz():
    sim = Simulator("curves01", render=False, vehicle="van", dt=0.05)
    ep = episode_routes("curves01", "navigation", 1, seed=3)[0]
    obs = sim.reset(seed=0, start=ep.start, goal=ep.goal)
    expert = sim.expert()
    while not obs.info.goal_reached and obs.info.time < time_budget(ep.length):
        obs = sim.step(expert(obs))
    assert obs.info.goal_reached and obs.info.infractions == {"opposite_lane": 0, "off_road": 0}
    assert sim.world.params.wheelbase == 3.3


def test_recorder_writes_the_vehicle_and_the_control_period(tmp_path):
    cfg = CollectConfig(
        town="curves02",
        weathers=(1,),
        episodes=1,
        n_vehicles=2,
        n_pedestrians=2,
        min_route_length=60.0,
        max_frames=30,
        vehicle="van",
        dt=0.05,
        dt_jitter=0.2,
    )
    (path,) = collect(cfg, tmp_path, progress=False).files
    with h5py.File(path) as f:
        assert f.attrs["vehicle_wheelbase_m"] == 3.3
        assert f.attrs["vehicle_max_steer_deg"] == pytest.approx(30.0)
        assert f.attrs["control_period_s"] == 0.05
        game_ms = f[cil.TARGETS_KEY][:, cil.GAME_TIME]
    step = np.diff(game_ms)
    assert len(step) == 29 and np.all(step > 40 - 1e-3) and np.all(step < 60 + 1e-3) and step.std() > 1.0


def test_cli_takes_the_vehicle_and_lists_the_network_towns(capsys):
    from sncm.simulator.cli import build_parser, main

    args = build_parser().parse_args(
        ["collect", "--out", "x", "--vehicle", "van", "--dt", "0.05", "--jitter", "0.1"]
    )
    assert (args.vehicle, args.dt, args.jitter) == ("van", 0.05, 0.1)
    assert build_parser().parse_args(["show", "--vehicle", "van"]).vehicle == "van"
    assert main(["towns"]) == 0
    out = capsys.readouterr().out
    assert "curves01:" in out and "1 roundabout" in out and "1 5-way" in out
