"""Routes and commands on hand-made layouts: the right turns, the right commands at the right places."""

from __future__ import annotations

import heapq

import numpy as np
import pytest

from sncm.commands import Command
from sncm.simulator.expert import Expert
from sncm.simulator.lanes import Turn
from sncm.simulator.planner import COMMAND_DISTANCE, plan_route
from sncm.simulator.world import World


def lane(town, a: str, b: str) -> int:
    lay = town.layout
    ia, ib = lay.node_names.index(a), lay.node_names.index(b)
    road = next(r for r, pair in enumerate(lay.roads) if set(pair) == {ia, ib})
    return town.lanes.lane_of[(road, ia)]


def pose(town, a: str, b: str, s: float):
    return town.lanes.lane_pose(lane(town, a, b), s)


def commands_along(route) -> list[tuple[float, float, Command]]:
    """(from s, to s, command) runs along the route."""
    runs, start = [], 0
    for i in range(1, len(route.s) + 1):
        if i == len(route.s) or route.command[i] != route.command[start]:
            runs.append((route.s[start], route.s[i - 1], Command(int(route.command[start]))))
            start = i
    return runs


@pytest.mark.parametrize(
    "start, goal, turn",
    [
        (("A", "B"), ("B", "E"), Turn.LEFT),
        (("E", "B"), ("B", "A"), Turn.RIGHT),
        (("A", "B"), ("B", "C"), Turn.STRAIGHT),
    ],
)
def test_t_junction_commands_before_and_after(theta, start, goal, turn):
    route = plan_route(theta.lanes, pose(theta, *start, 20.0), pose(theta, *goal, 30.0))
    assert [j.turn for j in route.junctions] == [turn]
    j = route.junctions[0]
    assert j.node == theta.layout.node_names.index("B") and j.at_junction
    runs = commands_along(route)
    assert [r[2] for r in runs] == [Command.FOLLOW_LANE, turn.command, Command.FOLLOW_LANE]
    # the turn command starts COMMAND_DISTANCE before the junction and ends where the connector ends
    assert runs[1][0] == pytest.approx(j.s_begin - COMMAND_DISTANCE, abs=0.6)
    assert runs[1][1] == pytest.approx(j.s_end, abs=0.6)
    assert route.length == pytest.approx(route.s[-1])


def test_route_geometry_is_continuous_and_on_lane_centres(theta):
    route = plan_route(theta.lanes, pose(theta, "A", "B", 20.0), pose(theta, "B", "E", 30.0))
    steps = np.linalg.norm(np.diff(route.xy, axis=0), axis=1)
    assert steps.max() < 0.55 and np.all(np.diff(route.s) > 0)
    assert route.xy[0] == pytest.approx([9.5 + 20.0, -1.75])  # right-hand lane of the eastbound road
    assert route.xy[-1] == pytest.approx([101.75, 9.5 + 30.0])  # northbound lane of B-E
    # a left turn is a quarter circle: the heading turns by +90 degrees
    assert np.degrees(route.heading[-1] - route.heading[0]) == pytest.approx(90.0)


def test_corner_gives_no_turn_command(theta):
    route = plan_route(theta.lanes, pose(theta, "B", "A", 20.0), pose(theta, "A", "D", 20.0))
    assert [(j.turn, j.at_junction) for j in route.junctions] == [(Turn.RIGHT, False)]
    assert set(route.command.tolist()) == {int(Command.FOLLOW_LANE)}
    assert route.n_turns == 1 and route.n_junctions == 0


def test_x_junction_offers_all_three_exits(grid):
    got = {}
    for goal in (("B1", "B2"), ("B1", "C1"), ("B1", "A1")):  # north, east, west from a northbound approach
        route = plan_route(grid.lanes, pose(grid, "B0", "B1", 30.0), pose(grid, *goal, 30.0))
        got[goal[1]] = [j.turn for j in route.junctions if j.at_junction]
    assert got == {"B2": [Turn.STRAIGHT], "C1": [Turn.RIGHT], "A1": [Turn.LEFT]}


def _dijkstra_length(graph, start, goal) -> float:
    best = {}
    heap = [(graph.pieces[start.piece].length - start.s, n) for n in graph.successors[start.piece]]
    heapq.heapify(heap)
    while heap:
        d, p = heapq.heappop(heap)
        if p in best:
            continue
        best[p] = d
        if p == goal.piece:
            return d + goal.s
        for n in graph.successors[p]:
            heapq.heappush(heap, (d + graph.pieces[p].length, n))
    raise AssertionError("unreachable")


def test_a_star_finds_the_shortest_route(grid):
    spawns = grid.spawn_points()
    rng = np.random.default_rng(0)
    for _ in range(25):
        a, b = rng.choice(len(spawns), 2, replace=False)
        if spawns[a].piece == spawns[b].piece:
            continue
        route = plan_route(grid.lanes, spawns[a], spawns[b])
        assert route.length == pytest.approx(_dijkstra_length(grid.lanes, spawns[a], spawns[b]), abs=1e-6)


def test_goal_behind_on_the_same_lane_loops_round(theta):
    route = plan_route(theta.lanes, pose(theta, "A", "B", 60.0), pose(theta, "A", "B", 10.0))
    assert route.pieces[0] == route.pieces[-1] and len(route.pieces) > 3
    assert route.length > 150


def test_driving_a_left_turn_the_world_says_left_before_and_follow_lane_after(theta):
    world = World(theta)
    world.reset(seed=0, start=pose(theta, "A", "B", 20.0), goal=pose(theta, "B", "E", 40.0))
    node = theta.layout.nodes[theta.layout.node_names.index("B")]
    expert = Expert(world)
    seen = []  # (distance along x before the junction centre or after it, command)
    while not world.info().goal_reached and world.time < 60:
        world.step(expert())
        seen.append((world.ego.x - node[0], world.ego.y - node[1], world.command))
    assert world.info().goal_reached
    before = [c for x, y, c in seen if -25 < x < -12 and y < 0]
    after = [c for x, y, c in seen if y > 15]
    far = [c for x, y, c in seen if x < -35]
    assert before and set(before) == {Command.LEFT}
    assert after and set(after) == {Command.FOLLOW_LANE}
    assert far and set(far) == {Command.FOLLOW_LANE}
    [event] = world.junctions.events
    assert (event.node_name, event.command, event.exit, event.mismatch) == (
        "B",
        Command.LEFT,
        Turn.LEFT,
        False,
    )
