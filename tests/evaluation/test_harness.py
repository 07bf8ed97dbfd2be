"""The episode harness against the protocol: success and time budget on a hand-made route, the
command mismatch metric on scripted drives, the expert near 100 %, resumable results, workers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sncm.evaluation.harness import ExpertDriver, Scene, run_episode
from sncm.evaluation.metrics import cell_metrics, summarise
from sncm.evaluation.protocol import (
    EpisodeSpec,
    Protocol,
    build_episodes,
    condition,
    pose_pairs,
    time_budget_s,
)
from sncm.evaluation.records import EpisodeRecord
from sncm.evaluation.runner import ResultsFileError, run_episodes
from sncm.simulator.expert import Expert, ExpertConfig
from sncm.simulator.kinematics import Control
from sncm.simulator.lanes import Turn
from sncm.simulator.planner import Route, plan_route
from sncm.simulator.town import load_town, town_from_dict

LOOP = {  # a 200 m x 60 m loop of four corners: one long straight lane eastwards along y = 0
    "name": "loop",
    "nodes": {"A": [0, 0], "B": [200, 0], "C": [200, 60], "D": [0, 60]},
    "roads": [["A", "B"], ["B", "C"], ["C", "D"], ["D", "A"]],
}


@pytest.fixture(scope="module")
def loop():
    town = town_from_dict(LOOP)
    spawns = town.spawn_points()
    east = [i for i, p in enumerate(spawns) if abs(p.heading) < 1e-6 and p.y < 10]
    start, goal = east[0], east[10]  # 100 m apart on the same lane
    route = plan_route(town.lanes, spawns[start], spawns[goal])
    spec = EpisodeSpec(
        id="loop/straight/w01/e000",
        condition="training",
        task="straight",
        town="loop",
        weather=1,
        index=0,
        start=start,
        goal=goal,
        seed=3,
        n_vehicles=0,
        n_pedestrians=0,
        route_length_m=route.length,
        n_turns=route.n_turns,
        time_budget_s=time_budget_s(route.length),
    )
    return Scene(towns={"loop": town}), spec


class Cruise:
    """The expert, at a chosen cruise speed; with ``stop_short`` it brakes hard that far from the goal."""

    needs_frames = False

    def __init__(self, speed: float, stop_short: float | None = None) -> None:
        self.name, self.speed, self.stop_short = f"cruise-{speed}", speed, stop_short

    def begin(self, sim):
        self.world = sim.world
        self.expert = sim.expert(ExpertConfig(cruise_speed=self.speed))

    def control(self, obs):
        if self.stop_short is not None and self.world.distance_to_goal < self.stop_short:
            return Control(0.0, 0.0, 1.0)
        return self.expert(obs)


def test_time_budget_and_success_rule_on_a_hand_made_route(loop):
    scene, spec = loop
    assert spec.route_length_m == pytest.approx(100.0, abs=0.01)
    assert spec.time_budget_s == pytest.approx(46.0, abs=0.01)
    steps_in_budget = math.ceil(spec.time_budget_s / 0.1)

    fast = run_episode(spec, Cruise(4.0), scene).to_row()  # 14.4 km/h: well within the budget
    assert fast["success"] and fast["ended"] == "goal" and fast["completion"] == 1.0
    assert fast["distance_to_goal_m"] <= 2.0 and fast["time_s"] < spec.time_budget_s

    slow = run_episode(spec, Cruise(2.0), scene).to_row()  # 7.2 km/h: the 100 m take about 50 s > 46 s
    assert not slow["success"] and slow["ended"] == "timeout"
    assert slow["steps"] == steps_in_budget and slow["time_s"] == pytest.approx(spec.time_budget_s, abs=0.1)
    assert slow["distance_to_goal_m"] > 2.0 and 0.8 < slow["completion"] < 1.0

    short = run_episode(
        spec, Cruise(4.0, stop_short=3.5), scene
    ).to_row()  # parks 2-3.5 m short: not a success
    assert not short["success"] and short["ended"] == "timeout"
    assert 2.0 < short["distance_to_goal_m"] < 3.5 and short["completion"] > 0.95


def test_nocrash_ends_an_episode_at_the_first_collision():
    r = pose_pairs(load_town("town01"), "straight", 1, seed=0)[0]
    spec = EpisodeSpec(
        id="training/straight/w01/e000",
        condition="training",
        task="straight",
        town="town01",
        weather=1,
        index=0,
        start=r.start_index,
        goal=r.goal_index,
        seed=1,
        n_vehicles=0,
        n_pedestrians=0,
        route_length_m=r.length,
        n_turns=0,
        time_budget_s=time_budget_s(r.length),
    )

    class Wall:  # full throttle, hard left: into the kerb-side objects or off the road
        name, needs_frames = "wall", False

        def begin(self, sim):
            pass

        def control(self, obs):
            return Control(-1.0, 1.0, 0.0)

    scene = Scene()
    corl = run_episode(spec, Wall(), scene).to_row()
    assert corl["ended"] == "timeout" and corl["steps"] == math.ceil(spec.time_budget_s / 0.1)
    assert sum(corl["collisions"].values()) >= 1  # it did hit something, and drove on
    nocrash = run_episode(spec, Wall(), scene, nocrash=True).to_row()
    assert nocrash["ended"] == "collision" and not nocrash["success"]
    assert nocrash["steps"] < corl["steps"] and sum(nocrash["collisions"].values()) == 1


class _OwnRoute:
    """The world as the expert sees it, but with a route the driver chose (no traffic here)."""

    def __init__(self, world, route: Route) -> None:
        self._world, self.route, self.route_index = world, route, 0

    def __getattr__(self, name):
        return getattr(self._world, name)

    def may_enter_next_junction(self) -> bool:
        return True

    def track(self) -> None:
        ego = self._world.ego
        k, _ = self.route.project(ego.x, ego.y, self.route_index)
        self.route_index = max(k, self.route_index)


class AlwaysRight:
    """Ignores the command: at every junction it takes the right exit (else straight, else left)."""

    name, needs_frames = "always-right", False
    PREFERENCE = {Turn.RIGHT: 0, Turn.STRAIGHT: 1, Turn.LEFT: 2}

    def begin(self, sim):
        world = sim.world
        g = world.town.lanes
        piece, s = g.locate(world.ego.x, world.ego.y, world.ego.heading)
        pieces = [piece]
        while len(pieces) < 40:
            succ = g.successors[pieces[-1]]
            pieces.append(min(succ, key=lambda p: self.PREFERENCE.get(g.pieces[p].turn, 0)))
        route = Route(g, pieces, g.lane_pose(piece, s), g.lane_pose(pieces[-1], g.pieces[pieces[-1]].length))
        self.view = _OwnRoute(world, route)
        self.expert = Expert(self.view)

    def control(self, obs):
        self.view.track()
        return self.expert(obs)


def _left_turn_episodes(town_name: str, n: int) -> list[EpisodeSpec]:
    town = load_town(town_name)
    out = []
    for r in pose_pairs(town, "one_turn", 25, seed=0):
        if "left" in r.junction_turns:
            out.append(
                EpisodeSpec(
                    id=f"training/one_turn/w01/e{len(out):03d}",
                    condition="training",
                    task="one_turn",
                    town=town_name,
                    weather=1,
                    index=len(out),
                    start=r.start_index,
                    goal=r.goal_index,
                    seed=0,
                    n_vehicles=0,
                    n_pedestrians=0,
                    route_length_m=r.length,
                    n_turns=1,
                    time_budget_s=time_budget_s(r.length),
                )
            )
        if len(out) == n:
            return out
    raise AssertionError("not enough left-turn episodes")


def test_mismatch_metric_on_scripted_drives():
    specs = _left_turn_episodes("town01", 3)
    scene = Scene()
    wrong = [run_episode(s, AlwaysRight(), scene).to_row() for s in specs]
    m = cell_metrics(wrong)
    assert sum(m["confusion"]["left"].values()) >= 3  # every episode met its left junction
    assert m["confusion"]["left"]["left"] == 0 and m["mismatch_by_command"]["left"] == 1.0
    assert m["confusion"]["left"]["right"] >= 1
    assert m["mismatch_by_command"]["right"] in (None, 0.0)  # told right, it goes right
    assert not any(r["success"] for r in wrong)
    right = [run_episode(s, ExpertDriver(), scene).to_row() for s in specs]
    e = cell_metrics(right)
    assert e["mismatch_rate"] == 0.0 and e["confusion"]["left"]["left"] >= 3
    assert all(r["success"] for r in right)


def test_metrics_on_hand_written_records():
    counter = iter(range(100))

    def rec(cond, task, success, junctions, km=1.0, col=0):
        """A typed record (``EpisodeRecord``) with the fields the metrics read; the rest placeholders."""
        return EpisodeRecord(
            id=f"{cond}/{task}/w01/e{next(counter):03d}",
            fingerprint="-",
            policy="hand",
            condition=cond,
            task=task,
            town="town01",
            weather=1,
            index=0,
            success=success,
            ended="goal" if success else "timeout",
            completion=1.0 if success else 0.5,
            time_s=10.0,
            steps=100,
            time_budget_s=60.0,
            route_length_m=km * 1000,
            distance_m=km * 1000,
            distance_to_goal_m=0.0,
            collisions={"vehicle": col, "pedestrian": 0, "other": 0},
            infractions={"opposite_lane": 1, "off_road": 0},
            junctions=[{"node": "n", "kind": "X", "command": c, "exit": x} for c, x in junctions],
            planned_junctions=None,
            replans=0,
            wall_s=2.0,
        ).to_row()

    records = [
        rec("training", "one_turn", True, [("left", "left"), ("follow_lane", "right")]),
        rec("training", "one_turn", False, [("left", "right"), ("straight", "straight")], col=2),
        rec("new_town", "straight", True, [("straight", "left")]),
    ]
    s = summarise(records, ["training", "new_town"], ["straight", "one_turn"])
    cell = s["cells"]["training"]["one_turn"]
    assert cell["success_pct"] == 50.0 and cell["avg_completion"] == 0.75
    assert (cell["junctions_commanded"], cell["mismatches"]) == (3, 1) and cell[
        "mismatch_rate"
    ] == pytest.approx(1 / 3)
    assert cell["confusion"]["follow_lane"]["right"] == 1  # kept in the table, not in the rate
    assert (
        cell["km_per_infraction"]["collision_vehicle"] == 1.0
        and cell["km_per_infraction"]["off_road"] is None
    )
    assert cell["km_per_infraction"]["opposite_lane"] == 1.0
    assert s["overall"]["mismatch_rate"] == pytest.approx(2 / 4)
    assert "one_turn" not in s["cells"]["new_town"] and s["by_task"]["straight"]["episodes"] == 1


def test_the_expert_scores_near_100_percent_without_traffic():
    proto = Protocol(
        tasks=("straight", "one_turn", "navigation"), conditions=("training", "new_town"), episodes=6
    )
    first_weather = {c: condition(c).weathers[0] for c in proto.conditions}  # the expert ignores the weather
    specs = [s for s in build_episodes(proto) if s.weather == first_weather[s.condition]]
    scene, driver = Scene(), ExpertDriver()
    records = [run_episode(s, driver, scene).to_row() for s in specs]
    s = summarise(records, proto.conditions, proto.tasks)
    assert s["overall"]["success_pct"] >= 95.0, [r["id"] for r in records if not r["success"]]
    assert s["overall"]["mismatch_rate"] == 0.0
    assert sum(s["overall"]["infractions"].values()) == 0


def _strip(records):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in records]


def test_results_are_resumable_and_workers_give_the_same_records(tmp_path):
    specs = build_episodes(Protocol(tasks=("straight",), conditions=("new_town",), episodes=2))[:6]
    path = tmp_path / "episodes.jsonl"
    first, stats = run_episodes(specs[:4], ExpertDriver, policy="expert", results_path=path, progress=False)
    assert stats.ran == 4 and stats.resumed == 0
    with path.open("a") as fh:
        fh.write('{"id": "torn')  # an interrupted write
    resumed, stats = run_episodes(specs, ExpertDriver, policy="expert", results_path=path, progress=False)
    assert stats.ran == 2 and stats.resumed == 4
    assert _strip(resumed[:4]) == _strip(first)
    parallel, stats = run_episodes(
        specs, ExpertDriver, policy="expert", results_path=tmp_path / "p.jsonl", workers=2, progress=False
    )
    assert stats.ran == 6 and _strip(parallel) == _strip(resumed)
    with pytest.raises(ResultsFileError, match="driven by 'expert'"):
        run_episodes(specs, ExpertDriver, policy="other", results_path=path, progress=False)
    lines = [r for x in path.read_text().splitlines() if (r := json.loads(x))["id"].startswith("new")]
    lines[0]["fingerprint"] = "0" * 16
    bad = tmp_path / "bad.jsonl"
    bad.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    with pytest.raises(ResultsFileError, match="another protocol or seed"):
        run_episodes(specs, ExpertDriver, policy="expert", results_path=bad, progress=False)
    assert np.isfinite([r["completion"] for r in resumed]).all()
