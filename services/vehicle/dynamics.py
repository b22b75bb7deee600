"""Simulated truck controller: speed command from the safety frame, route following, kinematics. Pure.

Rear-wheel-steer kinematics (same convention as services/safety/fields.py): the pose (x_m, y_m, yaw_rad)
is that of the vehicle frame (rear axle centre) in the yard frame; the front axle is fixed and drives,
so the front axle centre moves along the heading at `speed_mps` and the yaw rate is
speed x tan(steer) / wheelbase; the rear axle centre moves sideways at -speed x tan(steer)
(steer > 0: turning left, the rear swings right).

Speed: v_target = min(v_plan, cap) in DRIVE and SLOW, 0 in STOP and FAULT, and 0 when no valid frame has
arrived for the E2E timeout (the controller's own safe state: brake to stop). Speed changes are limited
to accel_mps2 / decel_mps2 (1.0 m/s^2 loaded), steering to steer_rate_radps.
Route following: pure pursuit of the front axle centre on the route polyline (RouteSpec from
forksense/scenario.py), slowing to stop at the end of a route that does not loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from forksense.can.dbc import SafetyFrame, SafetyState
from forksense.scenario import RouteSpec


@dataclass(frozen=True)
class VehicleParams:
    wheelbase_m: float = 1.6
    accel_mps2: float = 0.5
    decel_mps2: float = 1.0
    max_steer_rad: float = 1.0
    steer_rate_radps: float = 1.5
    lookahead_min_m: float = 2.0
    lookahead_time_s: float = 1.0


@dataclass(frozen=True)
class SimState:
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float = 0.0  # front axle centre, >= 0 (the route is driven forward)
    steer_rad: float = 0.0
    progress_m: float = 0.0  # distance driven along the route by the rear axle centre


def start_state(route: RouteSpec) -> SimState:
    x, y, yaw = route.pose_at(0.0)
    return SimState(x, y, yaw)


def target_speed(frame: SafetyFrame | None, link_ok: bool, v_plan_mps: float) -> float:
    """v = min(v_plan, v_perception); 0 on STOP, FAULT or a dead link."""
    if not link_ok or frame is None or frame.state in (SafetyState.STOP, SafetyState.FAULT):
        return 0.0
    return max(0.0, min(v_plan_mps, frame.speed_cap_mps))


def _approach(value: float, target: float, up: float, down: float) -> float:
    if target > value:
        return min(target, value + up)
    return max(target, value - down)


def step(
    state: SimState, v_target_mps: float, steer_target_rad: float, p: VehicleParams, dt_s: float
) -> SimState:
    """Advance by dt_s with rate-limited speed and steering (explicit Euler at the controller rate)."""
    v = _approach(state.speed_mps, max(0.0, v_target_mps), p.accel_mps2 * dt_s, p.decel_mps2 * dt_s)
    target = max(-p.max_steer_rad, min(p.max_steer_rad, steer_target_rad))
    steer = _approach(state.steer_rad, target, p.steer_rate_radps * dt_s, p.steer_rate_radps * dt_s)
    v_mid = 0.5 * (state.speed_mps + v)
    tan_d = math.tan(steer)
    c, s = math.cos(state.yaw_rad), math.sin(state.yaw_rad)
    # rear axle centre velocity in the body frame: (v, -v tan(steer))
    x = state.x_m + v_mid * (c + tan_d * s) * dt_s
    y = state.y_m + v_mid * (s - tan_d * c) * dt_s
    yaw = state.yaw_rad + v_mid * tan_d / p.wheelbase_m * dt_s
    yaw = math.atan2(math.sin(yaw), math.cos(yaw))
    return SimState(x, y, yaw, v, steer, state.progress_m + abs(v_mid) * math.hypot(1.0, tan_d) * dt_s)


def pursue(route: RouteSpec, state: SimState, p: VehicleParams) -> tuple[float, float]:
    """(steering angle, planned speed) to follow the route from this state."""
    front_x = state.x_m + p.wheelbase_m * math.cos(state.yaw_rad)
    front_y = state.y_m + p.wheelbase_m * math.sin(state.yaw_rad)
    lookahead = max(p.lookahead_min_m, p.lookahead_time_s * state.speed_mps)
    tx, ty, _ = route.pose_at(state.progress_m + p.wheelbase_m + lookahead)
    alpha = math.atan2(ty - front_y, tx - front_x) - state.yaw_rad
    dist = max(1e-6, math.hypot(tx - front_x, ty - front_y))
    curvature = 2.0 * math.sin(alpha) / dist
    steer = math.atan(curvature * p.wheelbase_m)
    v_plan = route.planned_speed_mps
    if not route.loop:
        remaining = max(0.0, route.length_m() - state.progress_m - p.wheelbase_m)
        v_plan = min(v_plan, math.sqrt(2.0 * p.decel_mps2 * remaining))
    return steer, v_plan


def with_speed(state: SimState, speed_mps: float) -> SimState:
    return replace(state, speed_mps=speed_mps)
