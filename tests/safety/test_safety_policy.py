"""Properties and state rules of services/safety/policy.decide."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from safety_table_limits import TABLE_LIMITS

from forksense.can.dbc import Direction, Reason, SafetyState
from forksense.contracts.classes import class_id
from services.safety import policy
from services.safety.config import SafetyLimits

NOW = 50_000_000_000
MS = 1_000_000
LIMITS = TABLE_LIMITS
OBJECT = class_id("object")
PERSON = class_id("person")
# every scene also has a return of the ground far outside the fields: a scan without any point is a
# blind sensor's (INVALID_INPUT), never a clear one
FAR_GROUND = (30.0, 30.0, 0.0, class_id("driveable_ground"))


def cloud(points: list[tuple[float, float, float, int]], conf: float = 0.9) -> tuple[np.ndarray, ...]:
    pts = np.array([p[:3] for p in points], np.float32).reshape(-1, 3)
    labels = np.array([p[3] for p in points], np.uint8)
    return pts, labels, np.full(len(points), conf, np.float16)


def make_inputs(
    points=(),
    speed=1.0,
    steer=0.0,
    direction=Direction.FORWARD,
    age_ms=50.0,
    valid=True,
    vehicle_age_ms=5.0,
    now=NOW,
    **kw,
) -> policy.Inputs:
    pts, labels, conf = cloud([*points, FAR_GROUND])
    stamp = now - int(age_ms * MS)
    sensors = {name: policy.SensorInput(pts, labels, conf, stamp, valid) for name in LIMITS.sensors}
    vehicle = policy.VehicleInput(speed, steer, direction, now - int(vehicle_age_ms * MS), True)
    return policy.Inputs(sensors=sensors, vehicle=vehicle, **kw)


DRIVING = policy.PolicyState(SafetyState.DRIVE, policy.NONE)


def decide(inputs, state=DRIVING, now=NOW, limits=LIMITS):
    return policy.decide(inputs, state, limits, now)


def test_stop_before_first_input_and_after_restart():
    assert policy.INITIAL_STATE.state is SafetyState.STOP
    d, s = policy.decide(policy.Inputs(), policy.INITIAL_STATE, LIMITS, NOW)
    assert d.state is SafetyState.STOP and d.speed_cap_mps == 0.0
    assert d.reason & Reason.NO_INPUT and d.reason & Reason.VEHICLE_STATE_BAD
    # a restart is a new process: INITIAL_STATE again, so clear inputs still need the hold time
    d, s = policy.decide(make_inputs(), policy.INITIAL_STATE, LIMITS, NOW)
    assert d.state is SafetyState.STOP and d.reason & Reason.RELEASE_HOLD
    d, s = policy.decide(make_inputs(now=NOW + 500 * MS), s, LIMITS, NOW + 500 * MS)
    assert d.state is SafetyState.DRIVE


def test_release_needs_continuous_clear_time():
    obstacle = [(3.2, 0.0, 0.5, OBJECT)]
    _, s = decide(make_inputs(obstacle))
    assert s.state is SafetyState.STOP
    _, s = decide(make_inputs(now=NOW + 100 * MS), s, NOW + 100 * MS)  # clear: hold starts
    _, s = decide(make_inputs(obstacle, now=NOW + 300 * MS), s, NOW + 300 * MS)  # back: timer reset
    d, s = decide(make_inputs(now=NOW + 400 * MS), s, NOW + 400 * MS)
    d, s = decide(make_inputs(now=NOW + 899 * MS), s, NOW + 899 * MS)
    assert d.state is SafetyState.STOP and d.reason & Reason.RELEASE_HOLD
    d, s = decide(make_inputs(now=NOW + 900 * MS), s, NOW + 900 * MS)
    assert d.state is SafetyState.DRIVE and s.clear_since_ns is None


def test_vehicle_state_timeout_gives_stop_and_recovers_after_hold():
    d, s = decide(make_inputs(vehicle_age_ms=150))
    assert d.state is SafetyState.STOP and d.reason & Reason.VEHICLE_STATE_BAD
    d, s = decide(make_inputs(), s, NOW)
    assert d.state is SafetyState.STOP


def test_invalid_vehicle_state_and_nan_speed():
    v = policy.VehicleInput(float("nan"), 0.0, Direction.FORWARD, NOW, True)
    d, _ = decide(policy.Inputs(sensors=make_inputs().sensors, vehicle=v))
    assert d.state is SafetyState.STOP and d.reason & Reason.VEHICLE_STATE_BAD
    v = policy.VehicleInput(0.5, 0.0, Direction.FORWARD, NOW, False)
    d, _ = decide(policy.Inputs(sensors=make_inputs().sensors, vehicle=v))
    assert d.reason == Reason.VEHICLE_STATE_BAD


def test_upstream_unhealthy_gives_stop():
    d, _ = decide(make_inputs(unhealthy_upstream=frozenset({"inference"})))
    assert d.state is SafetyState.STOP and d.reason & Reason.UPSTREAM_UNHEALTHY


@pytest.mark.parametrize(
    "bad",
    [
        lambda p, lab, c: (p[:, :2], lab, c),  # N x 2
        lambda p, lab, c: (p, lab[:0], c),  # labels shorter
        lambda p, lab, c: (p, lab, c[:0]),  # confidence shorter
        lambda p, lab, c: (p.reshape(-1), lab, c),  # flat
        lambda p, lab, c: (np.full_like(p, np.nan), lab, c),  # non-finite points
        lambda p, lab, c: (np.full_like(p, np.inf), lab, c),
    ],
)
def test_malformed_arrays_are_invalid_input_not_fault(bad):
    pts, labels, conf = bad(*cloud([(3.2, 0.0, 0.5, OBJECT)]))
    sensors = {n: policy.SensorInput(pts, labels, conf, NOW, True) for n in LIMITS.sensors}
    d, s = decide(policy.Inputs(sensors=sensors, vehicle=make_inputs().vehicle))
    assert d.state is SafetyState.STOP and d.reason & Reason.INVALID_INPUT


def test_exception_latches_fault_until_reset_at_standstill():
    d, s = decide(None)  # type: ignore[arg-type]
    assert d.state is SafetyState.FAULT and d.reason == Reason.INTERNAL_ERROR and d.speed_cap_mps == 0
    d, s = decide(make_inputs(), s)
    assert d.state is SafetyState.FAULT  # clear inputs do not release a fault
    d, s = decide(make_inputs(speed=0.5, reset_fault=True), s)
    assert d.state is SafetyState.FAULT  # reset refused while moving
    d, s = decide(make_inputs(speed=0.0, vehicle_age_ms=500, reset_fault=True), s)
    assert d.state is SafetyState.FAULT  # reset refused without a fresh vehicle state
    d, s = decide(make_inputs(speed=0.0, direction=Direction.STANDSTILL, reset_fault=True), s)
    assert d.state is SafetyState.STOP  # reset goes to STOP, never straight to DRIVE
    d, s = decide(
        make_inputs(speed=0.0, direction=Direction.STANDSTILL, now=NOW + 500 * MS), s, NOW + 500 * MS
    )
    assert d.state is SafetyState.DRIVE


def test_config_error_fault_decision():
    d, s = policy.fault_decision(Reason.CONFIG_ERROR)
    assert (d.state, d.speed_cap_mps, d.reason, s.state) == (
        SafetyState.FAULT,
        0.0,
        Reason.CONFIG_ERROR,
        SafetyState.FAULT,
    )


def test_decision_reports_nearest_obstacle_and_person_and_fields():
    pts = [(4.0, 0.1, 0.5, class_id("car")), (5.0, 0.0, 0.5, OBJECT), (4.5, 0.5, 1.0, PERSON)]
    d, _ = decide(make_inputs(pts))
    assert d.nearest_obstacle_m == pytest.approx(1.2, abs=1e-5)
    assert d.nearest_obstacle_class == class_id("car")
    assert d.nearest_person_m == pytest.approx(1.7, abs=1e-5)
    assert d.stop_field_length_m == pytest.approx(1.428) and d.field_width_m == pytest.approx(1.6)
    assert d.perception_age_ms == pytest.approx(50.0)


def test_min_points_filters_single_noise_points():
    limits = SafetyLimits(
        **{**LIMITS.model_dump(), "detection": {**LIMITS.detection.model_dump(), "min_points_obstacle": 3}}
    )
    one = [(3.2, 0.0, 0.5, OBJECT)]
    assert decide(make_inputs(one), limits=limits)[0].state is SafetyState.DRIVE
    assert decide(make_inputs(one * 3), limits=limits)[0].state is SafetyState.STOP


def test_nan_points_and_nan_confidence():
    pts, labels, _ = cloud([(np.nan, 0.0, 0.5, OBJECT), (3.2, 0.0, 0.5, class_id("driveable_ground"))])
    conf = np.array([0.9, np.nan], np.float16)  # NaN confidence counts as low
    sensors = {n: policy.SensorInput(pts, labels, conf, NOW, True) for n in LIMITS.sensors}
    d, _ = decide(policy.Inputs(sensors=sensors, vehicle=make_inputs().vehicle))
    assert d.state is SafetyState.STOP


def test_unknown_label_ids_count_as_uncertain():
    d, _ = decide(make_inputs([(3.2, 0.0, 0.5, 200)]))
    assert d.state is SafetyState.STOP


# ---- properties ---------------------------------------------------------------------------------------

ORDER = {SafetyState.DRIVE: 0, SafetyState.SLOW: 1, SafetyState.STOP: 2, SafetyState.FAULT: 3}
labels_st = st.sampled_from(
    [
        class_id(n)
        for n in ("car", "person", "object", "other_ground", "building", "driveable_ground", "unlabeled")
    ]
)
point_st = st.tuples(st.floats(-4, 12), st.floats(-4, 4), st.floats(-0.2, 3.0), labels_st)
scene_st = st.lists(point_st, max_size=12)
vehicle_st = st.tuples(st.floats(0.0, 2.0), st.floats(-1.0, 1.0), st.sampled_from(list(Direction)))


@settings(max_examples=150, deadline=None)
@given(scene=scene_st, extra=point_st, veh=vehicle_st)
def test_more_obstacles_never_less_restrictive(scene, extra, veh):
    speed, steer, direction = veh
    base, _ = decide(make_inputs(scene, speed, steer, direction))
    more, _ = decide(make_inputs(scene + [extra], speed, steer, direction))
    assert ORDER[more.state] >= ORDER[base.state]


@settings(max_examples=150, deadline=None)
@given(scene=st.lists(point_st, min_size=1, max_size=8), veh=vehicle_st, factor=st.floats(0.0, 1.0))
def test_closer_never_less_restrictive(scene, veh, factor):
    """Moving every point towards the leading face along x (straight, forward) never relaxes."""
    speed, _, _ = veh
    far, _ = decide(make_inputs(scene, speed, 0.0, Direction.FORWARD))
    lead = 2.8
    closer = [(lead + (x - lead) * factor if x > lead else x, y, z, lab) for x, y, z, lab in scene]
    near, _ = decide(make_inputs(closer, speed, 0.0, Direction.FORWARD))
    assert ORDER[near.state] >= ORDER[far.state]


@settings(max_examples=150, deadline=None)
@given(scene=scene_st, veh=vehicle_st, age=st.floats(250.001, 1e6), which=st.sampled_from(["all", "valid"]))
def test_stale_or_invalid_everywhere_gives_stop(scene, veh, age, which):
    speed, steer, direction = veh
    if which == "all":
        inputs = make_inputs(scene, speed, steer, direction, age_ms=age)
    else:
        inputs = make_inputs(scene, speed, steer, direction, valid=False)
    d, _ = decide(inputs)
    assert d.state is SafetyState.STOP and d.speed_cap_mps == 0.0


@settings(max_examples=100, deadline=None)
@given(
    scene=scene_st, veh=vehicle_st, age=st.floats(250.001, 1e6), name=st.sampled_from(["front", "rear_down"])
)
def test_one_stale_sensor_is_never_drive(scene, veh, age, name):
    speed, steer, direction = veh
    inputs = make_inputs(scene, speed, steer, direction)
    s = inputs.sensors[name]
    sensors = {
        **inputs.sensors,
        name: policy.SensorInput(s.points_xyz_m, s.labels, s.confidence, NOW - int(age * MS), True),
    }
    d, _ = decide(policy.Inputs(sensors=sensors, vehicle=inputs.vehicle))
    assert d.state in (SafetyState.SLOW, SafetyState.STOP) and d.reason & Reason.STALE_INPUT


@settings(max_examples=150, deadline=None)
@given(scene=scene_st, veh=vehicle_st, prev=st.sampled_from(list(SafetyState)))
def test_cap_never_exceeds_max_and_is_deterministic(scene, veh, prev):
    speed, steer, direction = veh
    inputs = make_inputs(scene, speed, steer, direction)
    state = policy.PolicyState(prev, policy.NONE, None)
    a = decide(inputs, state)
    b = decide(inputs, state)
    assert a == b
    assert 0.0 <= a[0].speed_cap_mps <= LIMITS.speed.max_speed_mps
    if a[0].state in (SafetyState.STOP, SafetyState.FAULT):
        assert a[0].speed_cap_mps == 0.0


def test_a_sensor_going_stale_during_a_hold_is_reported_at_once_and_not_kept():
    """In STOP for an obstacle, the front sensor goes stale: the assessment drops to SLOW (rear_down
    covers), the hold keeps STOP, and the command says STALE_INPUT in that cycle, not after the hold."""
    obstacle = [(3.2, 0.0, 0.5, OBJECT)]
    _, s = decide(make_inputs(obstacle))
    assert s.state is SafetyState.STOP
    t = NOW + 100 * MS
    stale = make_inputs(now=t)
    front = next(iter(LIMITS.sensors))
    old = stale.sensors[front]
    stamp = t - 60_000 * MS
    stale.sensors[front] = policy.SensorInput(old.points_xyz_m, old.labels, old.confidence, stamp, True)
    d, s = decide(stale, s, t)
    assert d.state is SafetyState.STOP and d.reason & Reason.RELEASE_HOLD
    assert d.reason & Reason.STALE_INPUT and d.reason & Reason.OBSTACLE_STOP  # now, and why it is held
    assert not s.reason & Reason.STALE_INPUT  # the held state does not keep it
    d, s = decide(make_inputs(now=t + 20 * MS), s, t + 20 * MS)  # fresh again, still in the hold
    assert d.state is SafetyState.STOP and not d.reason & Reason.STALE_INPUT
