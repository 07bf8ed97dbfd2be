"""NoCrash's protocol on the embedded towns: traffic at the reference's density, fixed and disjoint
route sets, repetitions with their own traffic seeds, NoCrash's time-out and collision rule, and the
summary's mean ± sd over repetitions."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from sncm.evaluation import nocrash as nc
from sncm.evaluation import nocrash_cli as cli
from sncm.evaluation.harness import collision_impact
from sncm.evaluation.runner import DriverSpec
from sncm.simulator.collect import Takeover, TakeoverConfig
from sncm.simulator.kinematics import Control
from sncm.simulator.weather import get_weather


def test_traffic_keeps_the_reference_density_per_town():
    for town, carla_km in nc.CARLA_ROAD_KM.items():
        km = nc.road_km(town)
        assert 0.5 < km < carla_km  # the embedded towns are smaller than CARLA's
        assert nc.nocrash_traffic(town, "empty") == (0, 0)
        for task in ("regular", "dense"):
            cars, peds = nc.nocrash_traffic(town, task)
            ref_cars, ref_peds = nc.REFERENCE_TRAFFIC[town][task]
            assert abs(cars / km - ref_cars / carla_km) <= 0.5 / km + 1e-9  # same vehicles per km, rounded
            assert abs(peds / km - ref_peds / carla_km) <= 0.5 / km + 1e-9
    assert nc.nocrash_traffic("town01", "dense")[0] > nc.nocrash_traffic("town01", "regular")[0] > 0
    with pytest.raises(ValueError, match="NoCrash is defined on town01, town02"):
        nc.nocrash_traffic("town03", "dense")


def test_route_sets_are_fixed_and_validation_is_disjoint_from_test():
    for town in ("town01", "town02"):
        test, val = nc.nocrash_routes(town, "test"), nc.nocrash_routes(town, "validation")
        assert len(test) == len(val) == nc.ROUTES
        pairs = {(r.start_index, r.goal_index) for r in test}
        assert len(pairs) == nc.ROUTES and not pairs & {(r.start_index, r.goal_index) for r in val}
        assert [(r.start_index, r.goal_index) for r in nc.nocrash_routes(town, "test", 5)] == [
            (r.start_index, r.goal_index) for r in test[:5]
        ]  # --routes-per-town takes a prefix of the same list
        assert all(r.n_turns >= 2 and r.length >= 150 for r in test + val)


def test_full_protocol_counts_and_seeds():
    specs = nc.build_episodes(nc.NoCrashProtocol())
    assert len(specs) == 25 * 3 * (4 + 2 + 4 + 2) * 3  # routes x tasks x weathers x repetitions
    assert len({s.id for s in specs}) == len(specs)
    by_key = {}
    for s in specs:
        by_key.setdefault((s.town, s.index), {}).setdefault(s.repetition, set()).add(s.seed)
        assert s.time_budget_s == pytest.approx(s.route_length_m / (5 / 3.6) + 20, abs=1e-3)
        assert (s.n_vehicles, s.n_pedestrians) == nc.nocrash_traffic(s.town, s.task)
    for reps in by_key.values():
        seeds = [next(iter(reps[r])) for r in range(3)]
        assert all(len(reps[r]) == 1 for r in range(3))  # one traffic seed per repetition, any weather/task
        assert seeds == [seeds[0], seeds[0] + 1, seeds[0] + 2]  # repetition r: base + r
    assert {s.weather for s in specs if s.condition == "new_weather"} == {10, 14}
    assert get_weather(10).carla_name == "WetSunset" and get_weather(10).split == "test"
    val = nc.build_episodes(nc.NoCrashProtocol(split="validation", repetitions=1))
    assert not {s.id for s in val} & {s.id for s in specs}


def test_protocol_rejects_bad_settings():
    with pytest.raises(ValueError, match="NoCrash tasks"):
        nc.NoCrashProtocol(tasks=("navigation_dynamic",))
    with pytest.raises(ValueError, match="repetitions"):
        nc.NoCrashProtocol(repetitions=0)
    with pytest.raises(ValueError, match="routes per town"):
        nc.NoCrashProtocol(routes=26)
    with pytest.raises(ValueError, match="none of the weathers"):
        nc.NoCrashProtocol(conditions=("training",), weathers=(14,))
    assert cli.main(["--policy", "expert", "--out", "/nonexistent/x", "--repetitions", "0"]) == 2


def _obs(intensity: dict, collided: bool, speed: float = 0.0):
    return SimpleNamespace(
        speed=speed, info=SimpleNamespace(collision_intensity=intensity, collided=collided)
    )


def test_collision_rule_is_a_per_step_rise_above_the_kind_threshold():
    zero = {"vehicle": 0.0, "pedestrian": 0.0, "other": 0.0}
    light = {**zero, "vehicle": 150.0}  # 0.1 m/s closing speed at 1500 kg
    hard = {**zero, "pedestrian": 3000.0}
    t = nc.COLLISION_THRESHOLDS
    assert collision_impact(_obs(zero, False, 4.0), _obs(light, True), t) is None  # a touch is not a crash
    assert collision_impact(_obs(zero, False, 4.0), _obs(light, True)) == {
        "kind": "vehicle",
        "speed_ms": 4.0,
        "intensity": 150.0,
    }  # without thresholds any new contact counts (the old --nocrash rule)
    hit = collision_impact(_obs(light, False, 2.5), _obs({**light, **hard}, True), t)
    assert hit == {"kind": "pedestrian", "speed_ms": 2.5, "intensity": 3000.0}
    assert collision_impact(_obs(hard, False), _obs(hard, False), t) is None  # nothing new this step


def test_summary_is_mean_and_sd_over_repetitions():
    proto = nc.NoCrashProtocol(
        tasks=("regular",), conditions=("training",), routes=2, repetitions=3, weathers=(1,)
    )

    def row(rep, i, ok, impact=None):
        return {
            "task": "regular",
            "condition": "training",
            "repetition": rep,
            "success": ok,
            "ended": "goal" if ok else ("collision" if impact else "timeout"),
            "impact": impact,
            "distance_m": 500.0,
            "collisions": {"vehicle": 1 if impact else 0},
        }

    car = {"kind": "vehicle", "speed_ms": 3.0, "intensity": 4500.0}
    rows = [
        row(0, 0, True),
        row(0, 1, True),
        row(1, 0, True),
        row(1, 1, False, car),
        row(2, 0, False),
        row(2, 1, False, car),
    ]
    cell = nc.summarise(rows, proto)["cells"]["regular"]["training"]
    assert cell["success_pct_per_repetition"] == [100.0, 50.0, 0.0]
    assert cell["success_pct_mean"] == 50.0 and cell["success_pct_sd"] == 50.0
    assert cell["endings"] == {
        "goal": 3,
        "timeout": 1,
        "collision_vehicle": 2,
        "collision_pedestrian": 0,
        "collision_other": 0,
    }
    assert cell["km_per_vehicle_collision"] == 1.5 and cell["impact_speed_ms_median"] == 3.0
    expert = {"summary": {"cells": {"regular": {"training": {"success_pct_mean": 80.0}}}}}
    assert nc.ratios({"summary": {"cells": {"regular": {"training": cell}}}}, expert) == {
        "regular": {"training": 62.5}
    }
    # the expert's share is taken over the repetitions the result has (here its first one)
    expert3 = {
        "summary": {"cells": {"regular": {"training": {"success_pct_per_repetition": [100.0, 40.0, 40.0]}}}}
    }
    one = {"success_pct_mean": 50.0, "success_pct_per_repetition": [50.0]}
    assert (
        nc.ratios({"summary": {"cells": {"regular": {"training": one}}}}, expert3)["regular"]["training"]
        == 50.0
    )


def test_ttc_takeover_fires_only_when_closing_in():
    drive = Control(0.0, 0.6, 0.0)
    off = Takeover(TakeoverConfig(), 0.1)
    assert not off.expert_drives(0.0, 0.0, 7.0, drive, gap=2.0)  # no TTC rule: the old recipe
    on = Takeover(TakeoverConfig(ttc_seconds=1.5), 0.1)
    assert not on.expert_drives(0.0, 0.0, 7.0, drive, gap=20.0)  # 2.9 s to go
    assert not on.expert_drives(0.0, 0.0, 0.3, drive, gap=0.1)  # crawling: not a closing-in
    assert on.expert_drives(0.0, 0.0, 7.0, drive, gap=7.0)  # 1 s: the expert brakes from here
    assert on.count == on.ttc_count == 1
    with pytest.raises(Exception, match="must be > 0"):
        TakeoverConfig(ttc_seconds=0.0)


def test_brake_takeover_fires_where_the_policy_brakes_far_less_than_the_expert():
    expert_brakes, expert_coasts = Control(0.0, 0.0, 0.97), Control(0.0, 0.0, 0.3)
    gentle = Control(0.0, 0.02, 0.24)  # what the first NoCrash recipe's policy did at a yield
    off = Takeover(TakeoverConfig(), 0.1)
    assert not off.expert_drives(0.0, 0.0, 6.0, expert_brakes, policy=gentle)  # no rule: the old recipes
    on = Takeover(TakeoverConfig(brake_gap=0.5), 0.1)
    assert not on.expert_drives(0.0, 0.0, 6.0, expert_coasts, policy=gentle)  # 0.06 apart
    assert not on.expert_drives(0.0, 0.0, 0.5, expert_brakes, policy=gentle)  # standing: nothing to label
    assert not on.expert_drives(0.0, 0.0, 6.0, expert_brakes)  # no policy action given: no comparison
    assert on.expert_drives(0.0, 0.0, 6.0, expert_brakes, policy=gentle)  # 0.73 apart
    assert on.count == on.brake_count == 1 and on.ttc_count == 0
    for bad in (0.0, 1.5):
        with pytest.raises(Exception, match="must be in"):
            TakeoverConfig(brake_gap=bad)


def test_expert_ceiling_and_blind_reference_on_dense_traffic(tmp_path):
    """The expert finishes dense episodes that the traffic-blind expert crashes in."""
    proto = nc.NoCrashProtocol(
        tasks=("dense",), conditions=("training",), routes=3, repetitions=1, weathers=(1,)
    )
    expert = nc.nocrash(proto, DriverSpec("expert", "expert"), tmp_path / "expert", workers=1, progress=False)
    blind = nc.nocrash(
        proto, DriverSpec("scripted", "blind", script="blind"), tmp_path / "blind", workers=1, progress=False
    )
    e, b = expert["summary"]["cells"]["dense"]["training"], blind["summary"]["cells"]["dense"]["training"]
    assert e["success"] == 3 and e["endings"]["goal"] == 3
    crashes = sum(v for k, v in b["endings"].items() if k.startswith("collision"))
    assert crashes >= 1 and b["success"] < 3
    rows = [json.loads(x) for x in (tmp_path / "blind" / "episodes.jsonl").read_text().splitlines()]
    assert all(r["impact"]["speed_ms"] >= 0 for r in rows if r["ended"] == "collision")
    # the report rebuilds from the records, with shares of the expert's success
    rebuilt = nc.rebuild_result(tmp_path / "blind", tmp_path / "expert")
    assert rebuilt["summary"] == blind["summary"]
    assert rebuilt["ratio_to_expert"]["dense"]["training"] == pytest.approx(100 * b["success"] / 3, abs=0.1)
    assert "Share of the expert" in nc.markdown(rebuilt)


def test_corl_bench_points_the_old_nocrash_flags_to_the_new_command(capsys):
    from sncm.evaluation.bench import main as bench

    assert bench(["--policy", "expert", "--out", "/nonexistent/x", "--nocrash"]) == 2
    assert "sncm-bench nocrash" in capsys.readouterr().err
    assert bench(["--policy", "expert", "--out", "/nonexistent/x", "--traffic-scale=2"]) == 2


def test_the_network_towns_are_nocrash_conditions_and_the_default_stays_the_grid(tmp_path):
    """curves_* conditions drive the network towns at their own density; the default is unchanged."""
    assert nc.NoCrashProtocol().conditions == ("training", "new_weather", "new_town", "new_town_weather")
    proto = nc.NoCrashProtocol(
        tasks=("regular",), conditions=("curves_new_town",), routes=2, repetitions=1, weathers=(1,)
    )
    specs = nc.build_episodes(proto)
    assert {s.town for s in specs} == {"curves02"} and len(specs) == 2
    assert nc.nocrash_traffic("curves02", "regular") != nc.nocrash_traffic("town01", "regular")
    res = nc.nocrash(proto, DriverSpec("expert", "expert"), tmp_path / "e", workers=1, progress=False)
    assert res["summary"]["cells"]["regular"]["curves_new_town"]["success"] == 2
    assert "Curves: new town" in nc.markdown(res)
    with pytest.raises(SystemExit) as bad:  # argparse's usage error names the conditions it knows
        cli.main(["--policy", "expert", "--out", str(tmp_path / "x"), "--conditions", "curves_nowhere"])
    assert bad.value.code == 2
