"""Network towns (roads beyond the grid): junction angles, commands by CARLA's angle rule,
roundabout passages, and the checks a layout file must pass."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sncm.commands import Command
from sncm.simulator.lanes import Turn
from sncm.simulator.layout import LayoutError, available_towns, layout_from_dict
from sncm.simulator.network import turn_of_angle
from sncm.simulator.planner import plan_route
from sncm.simulator.town import load_town, town_from_dict
from sncm.simulator.world import World

BARE = {"trees": False, "poles": False, "buildings": False}


def star(name: str, angles: list[float], length: float = 120.0, roundabout: float | None = None) -> dict:
    """A centre node O with one arm per angle [deg]; the arms' far ends are joined pairwise by an
    outer road through a via point, so every node has at least two roads and nothing dead-ends."""
    nodes = {"O": [0.0, 0.0]}
    roads: list = []
    for k, a in enumerate(angles):
        nodes[f"P{k}"] = [length * math.cos(math.radians(a)), length * math.sin(math.radians(a))]
        roads.append(["O", f"P{k}"])
    for k in range(len(angles)):
        a, b = angles[k], angles[(k + 1) % len(angles)]
        mid = math.radians(a + ((b - a) % 360.0) / 2)
        far = 2.2 * length
        roads.append(
            {
                "from": f"P{k}",
                "to": f"P{(k + 1) % len(angles)}",
                "via": [[far * math.cos(mid), far * math.sin(mid)]],
                "radius": 20,
            }
        )
    raw = {"name": name, "kind": "network", "nodes": nodes, "roads": roads, "decor": {"seed": 5, **BARE}}
    if roundabout:
        raw["roundabouts"] = {"O": {"radius": roundabout}}
    return raw


def exits_from(town, arm_angle: float) -> dict[str, list[float]]:
    """Commands -> exit angles [deg] for the lane arriving at O along the arm at ``arm_angle``."""
    lay, lanes = town.layout, town.lanes
    o = lay.node_names.index("O")
    for r, d in lay.arms(o):
        if (
            abs(math.degrees(math.atan2(d[1], d[0])) - arm_angle) < 1e-6
            or abs(abs(math.degrees(math.atan2(d[1], d[0])) - arm_angle) - 360) < 1e-6
        ):
            a, b = lay.roads[r]
            lane = lanes.lane_of[(r, b if a == o else a)]
            out: dict[str, list[float]] = {}
            for e in lanes.exits(lane):
                out.setdefault(e["turn"].value, []).append(round(e["angle"], 6))
            return out
    raise AssertionError(f"no arm at {arm_angle}")


def test_angle_rule_thresholds():
    assert turn_of_angle(0.0) == "straight"
    assert turn_of_angle(34.9) == turn_of_angle(-34.9) == "straight"
    assert turn_of_angle(35.1) == "left" and turn_of_angle(-35.1) == "right"
    assert turn_of_angle(150.0) == "left" and turn_of_angle(-150.0) == "right"


def test_y_junction_angles_and_commands():
    town = town_from_dict(star("y", [270.0, 45.0, 135.0]))  # stem south, branches at +-45 deg off north
    assert town.layout.node_kind(0) == "Y"
    from_stem = exits_from(town, 270.0)  # heading north
    assert from_stem == {"right": [-45.0], "left": [45.0]}
    assert exits_from(town, 45.0) == {"left": [45.0], "right": [-90.0]}  # heading 225 deg


def test_oblique_x_commands_follow_the_angle():
    town = town_from_dict(star("x60", [0.0, 60.0, 180.0, 240.0]))
    assert town.layout.node_kind(0) == "X"
    got = exits_from(town, 0.0)  # heading west: 60 -> -120 (right), 180 straight, 240 -> +60 (left)
    assert got["right"] == [-120.0] and got["left"] == [60.0] and abs(got["straight"][0]) < 1e-9
    got = exits_from(town, 60.0)  # heading 240: 0 -> +120 left, 180 -> -60 right, 240 straight
    assert got["left"] == [120.0] and got["right"] == [-60.0]
    radii = [1 / abs(p.curvature) for p in town.lanes.pieces if p.is_connector and p.curvature]
    assert min(radii) >= 7.5 - 1e-9  # the reach grows until every connector is drivable


def test_five_way_sharp_arms_make_a_bigger_junction():
    wide = town_from_dict(star("five", [0.0, 72.0, 144.0, 216.0, 288.0]))
    sharp = town_from_dict(star("sharp", [0.0, 40.0, 180.0]))
    assert wide.layout.node_kind(0) == "5-way"
    assert sharp.layout.reach[0] > wide.layout.reach[0] > 9.0
    # at a five-way, four exits share three commands: the command names the side, as in CARLA
    got = exits_from(wide, 0.0)
    assert sorted(len(v) for v in got.values()) == [1, 1, 2] or sorted(len(v) for v in got.values()) == [2, 2]


def test_roundabout_exits_by_the_angle_between_entry_and_exit():
    town = town_from_dict(star("ring", [0.0, 90.0, 180.0, 270.0], roundabout=14.0))
    assert town.layout.node_kind(0) == "roundabout"
    got = exits_from(town, 270.0)  # from the south, heading north; the ring runs anticlockwise
    assert got == {"right": [-90.0], "straight": [0.0], "left": [90.0, 180.0]}
    lanes = town.lanes
    o = town.layout.node_names.index("O")
    ring = [lanes.pieces[c] for c in lanes.connectors_at[o]]
    assert all(p.at_junction for p in ring)
    assert {round(1 / p.curvature, 6) for p in ring if p.curvature > 0} == {14.0}  # anticlockwise ring


def _route_through(town, arm_in: float, arm_out: float):
    lay, lanes = town.layout, town.lanes
    o = lay.node_names.index("O")
    arms = {round(math.degrees(math.atan2(d[1], d[0])) % 360, 6): r for r, d in lay.arms(o)}
    r_in, r_out = arms[arm_in % 360], arms[arm_out % 360]
    a, b = lay.roads[r_in]
    lane_in = lanes.lane_of[(r_in, b if a == o else a)]
    lane_out = lanes.chain_of[(r_out, o)][0]
    start = lanes.lane_pose(lane_in, lanes.pieces[lane_in].length - 60.0)
    goal = lanes.lane_pose(lane_out, 40.0)
    return plan_route(lanes, start, goal)


@pytest.mark.parametrize(("arm_out", "command"), [(0.0, "right"), (90.0, "straight"), (180.0, "left")])
def test_roundabout_route_is_one_passage_and_the_expert_takes_it(arm_out, command):
    town = town_from_dict(star("ring", [0.0, 90.0, 180.0, 270.0], roundabout=14.0))
    route = _route_through(town, 270.0, arm_out)
    (j,) = [j for j in route.junctions if j.at_junction]
    assert len(j.pieces) >= 3 and j.turn.value == command  # entry arc, ring pieces, exit arc
    before = route.command[route.s < j.s_begin - 25.0]
    assert set(before.tolist()) == {int(Command.FOLLOW_LANE)}
    assert Command(int(route.command[route.index_at(j.s_begin - 5.0)])).label == command
    assert Command(int(route.command[-1])) is Command.FOLLOW_LANE
    world = World(town)
    world.reset(seed=0, start=route.start, goal=route.goal)
    from sncm.simulator.expert import Expert

    expert = Expert(world)
    info = world.info()
    for _ in range(400):
        info = world.step(expert())
        if info.goal_reached:
            break
    assert info.goal_reached and not any(info.collisions.values())
    assert info.infractions == {"opposite_lane": 0, "off_road": 0}
    (event,) = [e for e in info.junctions if e.node_name == "O"]
    assert event.kind == "roundabout" and event.command.label == command and event.mismatch is False


def test_layout_checks_name_what_is_wrong():
    with pytest.raises(LayoutError, match="deg apart"):
        layout_from_dict(star("tight", [0.0, 20.0, 180.0]))
    raw = star("short", [0.0, 90.0, 180.0, 270.0], length=40.0)
    with pytest.raises(LayoutError, match="must run straight"):
        layout_from_dict(raw)
    raw = star("crossing", [0.0, 90.0, 180.0, 270.0])
    raw["roads"].append({"from": "P0", "to": "P2", "via": [[60, 60], [-60, 60]]})  # over the arm O-P1
    with pytest.raises(LayoutError, match="come within"):
        layout_from_dict(raw)
    raw = star("ring", [0.0, 50.0, 180.0], roundabout=14.0)
    with pytest.raises(LayoutError, match="roundabout needs"):
        layout_from_dict(raw)
    with pytest.raises(LayoutError, match="unknown keys"):
        layout_from_dict({**star("k", [0.0, 120.0, 240.0]), "lanes": 2})


def test_shipped_network_towns():
    assert {"curves01", "curves02"} <= set(available_towns())
    kinds, shared = {}, {}
    for name in ("curves01", "curves02"):
        town = load_town(name)
        lay, lanes = town.layout, town.lanes
        kinds[name] = {lay.node_kind(n) for n in range(len(lay.nodes))}
        shared[name] = set()  # approaches where two exits get the same command
        for lane in lanes.lane_of.values():
            turns = [e["turn"] for e in lanes.exits(lane) if abs(e["angle"]) < 179.0]
            if len(set(turns)) < len(turns):
                shared[name].add(lay.node_names[lanes.pieces[lane].to_node])
    assert shared == {"curves01": set(), "curves02": {"F", "C"}}  # the five-way, and C from F
    assert kinds["curves01"] >= {"roundabout", "Y", "T"}
    assert kinds["curves02"] >= {"roundabout", "X", "5-way", "corner"}
    assert "5-way" not in kinds["curves01"] and "X" not in kinds["curves01"]  # held-out geometry


def test_opposite_lane_detected_on_a_curve():
    town = load_town("curves01")
    lanes = town.lanes
    curved = next(p for p in lanes.pieces if not p.is_connector and abs(p.curvature) > 1e-3)
    x, y, h = curved.pose_at(curved.length / 2)
    pts_x, pts_y = np.array([float(x)]), np.array([float(y)])
    assert town.roadmap.surface_fractions(pts_x, pts_y, float(h)) == (0.0, 0.0)
    assert town.roadmap.surface_fractions(pts_x, pts_y, float(h) + math.pi)[0] == 1.0
    side = np.array([float(x) + 5.5 * math.sin(float(h))]), np.array([float(y) - 5.5 * math.cos(float(h))])
    assert town.roadmap.surface_fractions(*side, float(h))[1] == 1.0  # the sidewalk right of the lane
    assert Turn.LEFT.command is Command.LEFT


def test_junction_approaches_for_grid_and_network_towns():
    from sncm.evaluation.junctions import approaches
    from sncm.simulator.approaches import junction_approaches

    for name in ("town02",):  # the grid: the rows the junction test builds today
        mine = [
            (a["node"], a["lane"], a["connector"], a["exit_lane"], a["turn"])
            for a in junction_approaches(name)
        ]
        theirs = [
            (a["node"], a["lane"], a["connector"], a["exit_lane"], a["turn"])
            for a in approaches(load_town(name))
        ]
        assert mine == theirs
    town = load_town("curves01")
    rows = junction_approaches(town)
    ring = [r for r in rows if r["kind"] == "roundabout"]
    assert len(ring) == 4 * 4  # four arms, four ways out each (the fourth back the way it came)
    assert all(not town.lanes.pieces[r["exit_lane"]].is_connector and len(r["pieces"]) >= 3 for r in ring)
    assert all(r["turn"].value == turn_of_angle(r["angle_deg"]) for r in rows)


def test_ring_traffic_lets_a_car_already_entering_go_first():
    from sncm.simulator.traffic import STOP_LINE_OFFSET, Traffic

    town = town_from_dict(star("ring", [0.0, 90.0, 180.0, 270.0], roundabout=14.0))
    g = town.lanes
    t = Traffic(g, np.random.default_rng(0), 2)
    merge = t._merge
    ring_piece = int(np.flatnonzero(merge >= 0)[0])  # the ring piece an entry arc joins
    entry = int(merge[ring_piece])
    passing = next(p for p in range(len(g.pieces)) if ring_piece in g.successors[p] and p != entry)
    node = g.pieces[entry].from_node
    t.piece[:] = [entry, passing]
    t.s[:] = [0.5, 0.0]
    t.v[:] = [2.0, 5.0]
    t.next_piece[:] = [ring_piece, ring_piece]
    t.reservations = {node: {0: entry, 1: passing}}
    t.x, t.y, t.h = g.poses(t.piece, t.s)
    for _ in range(30):
        t.step(0.1, np.zeros((0, 2)), np.zeros(0), np.zeros(0), None)
        if (
            t.piece[0] == entry
        ):  # while the other car is on its entry arc, the ring car waits short of the join
            assert t.piece[1] == passing and t.s[1] < g.length[passing] - STOP_LINE_OFFSET + 1.0
    assert t.piece[0] != entry  # the entering car went first


def test_a_five_way_event_says_which_of_two_right_exits_was_taken():
    from sncm.simulator.expert import Expert

    town = town_from_dict(star("five", [0.0, 72.0, 144.0, 216.0, 288.0]))
    rights = []
    for arm_out in (72.0, 144.0):  # from the east arm (heading west) both are on the right
        route = _route_through(town, 0.0, arm_out)
        (j,) = [j for j in route.junctions if j.at_junction]
        world = World(town)
        world.reset(seed=0, start=route.start, goal=route.goal)
        expert = Expert(world)
        for _ in range(300):
            info = world.step(expert())
            if info.goal_reached:
                break
        (event,) = [e for e in info.junctions if e.node_name == "O"]
        exit_road = town.lanes.pieces[route.pieces[route.pieces.index(j.piece) + 1]].road
        assert event.exit.value == j.turn.value == "right" and event.mismatch is False
        assert event.exit_road == exit_road and event.angle == pytest.approx(j.angle, abs=1e-6)
        rights.append((event.exit_road, round(event.angle)))
    assert rights == [(rights[0][0], -108), (rights[1][0], -36)] and rights[0][0] != rights[1][0]
