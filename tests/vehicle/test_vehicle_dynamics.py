"""The simulated truck controller (services/vehicle/dynamics.py)."""

import math

import pytest

from forksense.can.dbc import Reason, SafetyFrame, SafetyState
from forksense.scenario import RouteSpec
from services.vehicle import dynamics as D

P = D.VehicleParams()


def frame(state: SafetyState, cap: float) -> SafetyFrame:
    return SafetyFrame(state, cap, None, 0, None, Reason(0), 0.0)


@pytest.mark.parametrize(
    ("f", "link", "plan", "expected"),
    [
        (frame(SafetyState.DRIVE, 2.0), True, 1.5, 1.5),
        (frame(SafetyState.SLOW, 0.5), True, 1.5, 0.5),
        (frame(SafetyState.STOP, 0.0), True, 1.5, 0.0),
        (frame(SafetyState.FAULT, 0.0), True, 1.5, 0.0),
        (frame(SafetyState.DRIVE, 2.0), False, 1.5, 0.0),  # dead link: own safe state
        (None, True, 1.5, 0.0),
    ],
)
def test_target_speed(f, link, plan, expected):
    assert D.target_speed(f, link, plan) == expected


def test_braking_at_configured_deceleration():
    s = D.with_speed(D.SimState(0.0, 0.0, 0.0), 1.5)
    t = 0.0
    while s.speed_mps > 0:
        s = D.step(s, 0.0, 0.0, P, 0.02)
        t += 0.02
    assert t == pytest.approx(1.5, abs=0.03)
    assert s.x_m == pytest.approx(1.5**2 / 2, abs=0.03)  # v^2 / 2a


def test_left_steer_turns_left_and_rear_swings_right():
    s = D.SimState(0.0, 0.0, 0.0, speed_mps=1.0, steer_rad=0.3)
    s1 = D.step(s, 1.0, 0.3, P, 0.02)
    assert s1.yaw_rad > 0
    assert s1.y_m < 0  # the rear axle centre moves right at first
    # a full circle of the front axle centre: radius wheelbase / tan(steer)
    for _ in range(int(2 * math.pi * (P.wheelbase_m / math.tan(0.3)) / 0.02)):
        s1 = D.step(s1, 1.0, 0.3, P, 0.02)
    assert math.hypot(s1.x_m, s1.y_m) < 0.1


def test_steering_rate_and_limit():
    s = D.step(D.SimState(0.0, 0.0, 0.0), 0.0, 5.0, P, 0.1)
    assert s.steer_rad == pytest.approx(0.15)
    for _ in range(100):
        s = D.step(s, 0.0, 5.0, P, 0.1)
    assert s.steer_rad == P.max_steer_rad


def test_follows_an_l_route_and_stops_at_its_end():
    route = RouteSpec(waypoints_m=[(0.0, 0.0), (20.0, 0.0), (20.0, 15.0)], planned_speed_mps=1.5)
    s = D.start_state(route)
    worst = 0.0
    for _ in range(int(60 / 0.02)):
        steer, v_plan = D.pursue(route, s, P)
        s = D.step(s, v_plan, steer, P, 0.02)
        fx, fy = s.x_m + P.wheelbase_m * math.cos(s.yaw_rad), s.y_m + P.wheelbase_m * math.sin(s.yaw_rad)
        off = min(abs(fy) if fx <= 20 else 1e9, abs(fx - 20.0) if fy >= 0 else 1e9)
        worst = max(worst, off)
    assert s.speed_mps == pytest.approx(0.0, abs=1e-6)
    assert worst < 1.0
    assert s.y_m > 10.0


def test_looping_route_keeps_planned_speed():
    route = RouteSpec(waypoints_m=[(0.0, 0.0), (30.0, 0.0), (30.0, 20.0), (0.0, 20.0)], loop=True)
    s = D.start_state(route)
    for _ in range(int(30 / 0.02)):
        steer, v_plan = D.pursue(route, s, P)
        s = D.step(s, v_plan, steer, P, 0.02)
    assert v_plan == route.planned_speed_mps
