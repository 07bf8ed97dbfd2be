"""The bicycle model against the analytic answers (straight line, constant-radius turn) and its limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sncm.errors import InvalidInputError
from sncm.simulator.kinematics import (
    DT,
    Control,
    VehicleParams,
    VehicleState,
    acceleration,
    advance,
    steer_to_angle,
    step_vehicle,
    turn_radius,
)

FREE = VehicleParams(rolling=0.0, drag=0.0)  # no resistances, so constant speed is exact


def test_straight_line_constant_speed():
    s = VehicleState(3.0, -2.0, math.radians(30), speed=8.0)
    for _ in range(50):
        s = step_vehicle(s, Control(0.0, 0.0, 0.0), FREE)
    t = 50 * DT
    assert s.x == pytest.approx(3.0 + 8.0 * t * math.cos(math.radians(30)))
    assert s.y == pytest.approx(-2.0 + 8.0 * t * math.sin(math.radians(30)))
    assert s.heading == pytest.approx(math.radians(30))
    assert s.speed == pytest.approx(8.0)


def test_straight_line_constant_acceleration():
    s = VehicleState(0.0, 0.0, 0.0, speed=2.0)
    for _ in range(30):
        s = advance(s, 0.0, 1.5, DT, FREE.wheelbase)
    t = 30 * DT
    assert s.x == pytest.approx(2.0 * t + 0.5 * 1.5 * t * t)
    assert s.speed == pytest.approx(2.0 + 1.5 * t)
    assert s.y == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("steer", [-0.6, -0.25, 0.4, 1.0])
def test_constant_steer_drives_a_circle_of_the_analytic_radius(steer):
    v, n = 5.0, 200
    delta = steer_to_angle(steer, FREE)
    beta = math.atan(math.tan(delta) / 2)
    radius = FREE.wheelbase / (2 * math.sin(abs(beta)))
    assert turn_radius(delta) == pytest.approx(radius)
    s = VehicleState(0.0, 0.0, 0.0, speed=v)
    # the centre of the circle lies to the side the car turns to, perpendicular to its velocity
    side = 1.0 if delta > 0 else -1.0  # steer < 0 is left, i.e. counter-clockwise
    theta = beta  # direction of travel at the start
    centre = np.array([-side * radius * math.sin(theta), side * radius * math.cos(theta)])
    pts = []
    for _ in range(n):
        s = step_vehicle(s, Control(steer, 0.0, 0.0), FREE)
        pts.append((s.x, s.y))
    d = np.linalg.norm(np.array(pts) - centre, axis=1)
    assert d == pytest.approx(np.full(n, radius), rel=1e-9)
    yaw_rate = 2 * v * math.sin(beta) / FREE.wheelbase
    assert math.remainder(s.heading - yaw_rate * n * DT, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    first = step_vehicle(VehicleState(0.0, 0.0, 0.0, speed=v), Control(steer, 0.0, 0.0), FREE)
    assert (first.heading > 0) == (steer < 0)  # negative steer turns left (counter-clockwise)


def test_brakes_stop_the_car_without_reversing():
    s = VehicleState(0.0, 0.0, 0.0, speed=10.0)
    xs = []
    for _ in range(30):
        s = step_vehicle(s, Control(0.0, 0.0, 1.0), VehicleParams())
        xs.append(s.x)
    assert s.speed == 0.0
    assert np.all(np.diff(xs) >= 0)  # never goes backwards
    # stopping distance is v^2 / 2a with a = full brake plus resistances at the start
    assert xs[-1] == pytest.approx(10.0**2 / (2 * VehicleParams().max_brake), rel=0.08)


def test_speed_limit_and_steering_limit():
    p = VehicleParams()
    s = VehicleState(0.0, 0.0, 0.0, speed=p.max_speed - 0.1)
    for _ in range(200):
        s = step_vehicle(s, Control(0.0, 1.0, 0.0), p)
    assert s.speed <= p.max_speed
    assert acceleration(Control(0.0, 1.0, 0.0), p.max_speed, p) < 0  # no engine force left at the top
    assert abs(steer_to_angle(1.0, p)) == pytest.approx(math.radians(35))
    assert steer_to_angle(1.0, p) < 0  # positive steer turns right (clockwise)


def test_full_throttle_from_rest():
    p = VehicleParams()
    s = VehicleState(0.0, 0.0, 0.0)
    s = step_vehicle(s, Control(0.0, 1.0, 0.0), p)
    assert s.speed == pytest.approx((p.max_accel - p.rolling) * DT)


@pytest.mark.parametrize("bad", [{"steer": 1.5}, {"throttle": -0.2}, {"brake": float("nan")}, {"steer": "x"}])
def test_controls_out_of_range_are_refused(bad):
    with pytest.raises(InvalidInputError, match="control"):
        Control(**bad)


def test_control_from_sequences_and_dicts():
    assert Control.of([0.1, 0.5, 0.0]) == Control(0.1, 0.5, 0.0)
    assert Control.of({"steer": -0.2}) == Control(-0.2, 0.0, 0.0)
    with pytest.raises(InvalidInputError, match="shape"):
        Control.of([0.1, 0.2])
    with pytest.raises(InvalidInputError, match="unknown keys"):
        Control.of({"gas": 1.0})
