"""Collisions by kind, lane infractions, and the exit taken at each junction against the command."""

from __future__ import annotations

import numpy as np
import pytest

from sncm.commands import Command
from sncm.simulator.expert import Expert
from sncm.simulator.kinematics import Control, VehicleState
from sncm.simulator.lanes import Turn
from sncm.simulator.pedestrians import crosswalk_distance
from sncm.simulator.planner import plan_route
from sncm.simulator.traffic import Traffic
from sncm.simulator.world import World

from .test_planner import pose

FULL = Control(0.0, 1.0, 0.0)


def drive(world, control, seconds: float, until=None) -> dict:
    info = world.info()
    for _ in range(int(seconds / world.cfg.dt)):
        info = world.step(control)
        if until is not None and until(info):
            break
    return info


def test_running_into_a_parked_car_is_a_vehicle_collision(bare_theta):
    world = World(bare_theta)
    world.reset(seed=0, start=pose(bare_theta, "A", "B", 10.0), goal=pose(bare_theta, "B", "C", 30.0))
    t = Traffic(bare_theta.lanes, np.random.default_rng(0), 0)
    t.piece, t.s = np.array([world.start.piece]), np.array([world.start.s + 15.0])
    t.v, t.cruise, t.colour = np.zeros(1), np.zeros(1), np.zeros(1, dtype=int)
    t.next_piece = np.array([bare_theta.lanes.successors[world.start.piece][0]])
    t.x, t.y, t.h = bare_theta.lanes.poses(t.piece, t.s)
    world.traffic = t
    info = drive(world, FULL, 10.0, until=lambda i: i.collided)
    assert info.collided and info.collisions == {"vehicle": 1, "pedestrian": 0, "other": 0}
    assert info.collision_intensity["vehicle"] > 1500 * 3.0  # hit at more than 3 m/s
    assert world.ego.speed == 0.0
    assert world.ego.x < t.x[0] - 4.4  # stopped at the bumper, not inside the car
    info = drive(world, FULL, 0.3)
    assert info.collisions["vehicle"] == 1  # pushing on is the same collision


def test_running_over_a_pedestrian_on_the_crosswalk(bare_theta):
    world = World(bare_theta)
    world.reset(
        seed=0, start=pose(bare_theta, "A", "B", 10.0), goal=pose(bare_theta, "B", "C", 30.0), n_pedestrians=1
    )
    walk = bare_theta.walk
    b = bare_theta.layout.nodes[1]
    x_cross = b[0] - crosswalk_distance(bare_theta.layout)
    # the crossing over the west arm of B, walked from south to north
    e = next(
        i for i in np.flatnonzero(walk.crossing) if abs(walk.a[i, 0] - x_cross) < 1e-6 and walk.a[i, 1] < 0
    )
    peds = world.pedestrians
    peds.edge[:] = e
    peds.s[:] = (-1.75 - walk.a[e, 1]) / (walk.b[e, 1] - walk.a[e, 1]) * walk.length[e]  # on the ego's lane
    peds.down[:] = True  # keeps it where it is
    peds.xy = peds._positions()
    info = drive(world, FULL, 15.0, until=lambda i: i.collided)
    assert info.collisions["pedestrian"] == 1 and info.collisions["vehicle"] == 0
    assert abs(world.ego.x + 2.25 - x_cross) < 1.5  # stopped with the bumper at the crosswalk


def test_driving_into_a_tree_is_a_collision_with_other(theta):
    world = World(theta)
    world.reset(seed=0, start=pose(theta, "A", "B", 10.0), goal=pose(theta, "B", "C", 30.0))
    tree = theta.decor.trees[
        np.argmin(np.abs(theta.decor.trees[:, 1] + 4.3) + np.abs(theta.decor.trees[:, 0] - 50))
    ]
    world.ego = VehicleState(tree[0] - 8.0, tree[1], 0.0)  # on the sidewalk, heading for the trunk
    info = drive(world, Control(0.0, 0.6, 0.0), 10.0, until=lambda i: i.collided)
    assert info.collisions == {"vehicle": 0, "pedestrian": 0, "other": 1}
    assert info.off_road > 0.5  # it was on the sidewalk


def test_crossing_into_the_opposite_lane_counts_once(bare_theta):
    world = World(bare_theta)
    info = world.reset(seed=0, start=pose(bare_theta, "A", "B", 5.0), goal=pose(bare_theta, "B", "C", 30.0))
    assert info.opposite_lane == 0.0 and info.off_road == 0.0
    fractions = []
    for _ in range(80):  # change into the other lane (y = +1.75) and drive on there
        want = float(np.clip(0.4 * (1.75 - world.ego.y), -0.25, 0.25))  # heading [rad]
        steer = float(np.clip(-2.0 * (want - world.ego.heading), -0.5, 0.5))
        info = world.step(Control(steer, 0.3, 0.0))
        fractions.append(info.opposite_lane)
    assert world.ego.y > 0.0  # left of the road centre: the westbound lane
    assert max(fractions) > 0.9
    assert info.infractions["opposite_lane"] == 1
    assert info.off_road == 0.0


def test_leaving_a_junction_by_another_exit_is_a_mismatch(theta):
    world = World(theta)
    start, goal = pose(theta, "A", "B", 20.0), pose(theta, "B", "E", 40.0)  # the command will be left
    world.reset(seed=0, start=start, goal=goal)
    straight_on = plan_route(theta.lanes, start, pose(theta, "B", "C", 60.0))
    expert = Expert(world, route=straight_on)
    commands = []
    for _ in range(250):
        info = world.step(expert())
        commands.append(info.command)
    [event] = info.junctions
    assert (event.command, event.exit, event.mismatch, event.kind) == (Command.LEFT, Turn.STRAIGHT, True, "T")
    assert event.as_dict()["mismatch"] is True
    assert info.replans >= 1  # the world plans again from the wrong road
    assert Command.LEFT in commands


def test_corners_are_recorded_without_a_command(theta):
    world = World(theta)
    world.reset(seed=0, start=pose(theta, "B", "A", 20.0), goal=pose(theta, "A", "D", 40.0))
    expert = Expert(world)
    info = drive_policy(world, expert, 40.0)
    [event] = info.junctions
    assert (event.kind, event.command, event.exit, event.mismatch) == (
        "corner",
        Command.FOLLOW_LANE,
        Turn.RIGHT,
        None,
    )


def drive_policy(world, policy, seconds: float) -> dict:
    info = world.info()
    for _ in range(int(seconds / world.cfg.dt)):
        info = world.step(policy())
        if info.goal_reached:
            break
    return info


def test_bad_reset_arguments_are_refused(theta):
    world = World(theta)
    with pytest.raises(ValueError, match="spawn point 99999"):
        world.reset(start=99999)
    with pytest.raises(ValueError, match="not on a lane centre line"):
        world.reset(start=(50.0, 30.0, 0.0))
    with pytest.raises(ValueError, match="n_vehicles"):
        world.reset(n_vehicles=-1)
    with pytest.raises(ValueError, match="reset"):
        World(theta).step(FULL)
