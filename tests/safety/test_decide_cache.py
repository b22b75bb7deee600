"""The per-message memo of services/safety/policy.decide (validity and the reach prefilter, computed once
per SensorInput) never changes a decision: cached and uncached decisions are equal bit for bit over random
clouds, vehicle states, configs and malformed inputs; the memo is used across cycles and a new message
(or other limits) is worked out afresh. The equivalence harness is itself checked against deliberately
wrong prefilters, so that it can fail."""

from __future__ import annotations

import contextlib
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forksense.can.dbc import Direction, Reason, SafetyState
from forksense.contracts.classes import CLASSES, class_id
from services.safety import fields as F
from services.safety import policy
from services.safety.config import SafetyLimits

NOW = 50_000_000_000
MS = 1_000_000
DEFAULT = SafetyLimits()
LABEL_IDS = [c.id for c in CLASSES] + [200, 255]  # unknown ids count as uncertain
STATES = [
    policy.INITIAL_STATE,
    policy.PolicyState(SafetyState.DRIVE, policy.NONE),
    policy.PolicyState(SafetyState.SLOW, Reason.OBSTACLE_SLOW, NOW - 300 * MS),
    policy.PolicyState(SafetyState.STOP, Reason.PERSON_STOP, NOW - 499 * MS),
]


@contextlib.contextmanager
def uncached():
    """decide() without the memo: validity and the full clouds, every call."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(policy, "_cached_well_formed", policy._well_formed)
        mp.setattr(policy, "_reduced", lambda sensor, limits: sensor)
        yield


def bits(result: tuple[policy.Decision, policy.PolicyState]) -> str:
    return repr(result)  # float repr round-trips: equal strings are equal bits (and tell -0.0 from 0.0)


# ---- random scenes -----------------------------------------------------------------------------------


def random_limits(rng: np.random.Generator) -> SafetyLimits:
    if rng.random() < 0.25:
        return DEFAULT
    n_bands = int(rng.integers(1, 6))
    bands = np.cumsum(rng.uniform(0.2, 1.2, n_bands)).round(3).tolist()
    max_speed = min(float(rng.uniform(0.3, 1.0)) * bands[-1], 5.0)
    sensors = {"front": {"sectors": ["forward"]}, "rear": {"sectors": ["reverse"]}}
    if rng.random() < 0.5:
        sensors = {"front": {"sectors": ["forward"]}, "rear_down": {"sectors": ["forward", "reverse"]}}
    return SafetyLimits(
        truck={
            "wheelbase_m": rng.uniform(0.8, 3.0),
            "width_m": rng.uniform(0.6, 2.0),
            "front_overhang_m": rng.uniform(0.0, 2.0),
            "rear_overhang_m": rng.uniform(0.0, 1.5),
            "max_steering_angle_rad": rng.uniform(0.3, 1.6),
            "max_steering_rate_radps": rng.uniform(0.0, 1.5),
        },
        reaction={"brake_buildup_ms": rng.uniform(0, 600), "inference_ms": rng.uniform(100, 500)},
        fields={
            "deceleration_mps2": rng.uniform(0.5, 3.0),
            "tolerance_factor": rng.uniform(1.0, 1.5),
            "length_margin_m": rng.uniform(0.0, 1.0),
            "slowdown_time_s": rng.uniform(0.0, 3.0),
            "lateral_margin_m": rng.uniform(0.0, 0.5),
            "person_lateral_margin_m": rng.uniform(0.0, 1.5),
            "person_length_margin_m": rng.uniform(0.0, 1.5),
            "speed_bands_mps": bands,
        },
        detection={
            "ground_z_m": rng.uniform(-0.5, 0.5),
            "obstacle_min_height_m": rng.uniform(0.0, 0.3),
            "person_min_height_m": rng.uniform(0.0, 0.3),
            "raised_ground_min_height_m": rng.uniform(0.0, 0.3),
            "max_height_m": rng.uniform(0.5, 3.0),
            "min_confidence": rng.uniform(0.0, 1.0),
            "min_points_obstacle": int(rng.integers(1, 4)),
            "min_points_person": int(rng.integers(1, 3)),
        },
        release={"hold_ms": rng.uniform(1, 600), "hysteresis_m": rng.uniform(0.0, 0.6)},
        speed={"max_speed_mps": max_speed, "slow_speed_mps": max_speed * rng.uniform(0.1, 1.0)},
        sensors=sensors,
    )


def reach_radius(limits: SafetyLimits) -> float:
    last = F.field_set(limits.fields.speed_bands_mps[-1], limits).person_slow
    return last.length_m + last.half_width_m + 2 * limits.release.hysteresis_m


def random_cloud(rng: np.random.Generator, limits: SafetyLimits) -> tuple[np.ndarray, ...]:
    """Points where it matters: on and around the fields of every band and steering angle (near their
    edges), at the reach of the prefilter, in the height band's edges, plus duplicates (ties in s with
    other labels) and far ones; dtypes vary. Some scenes are clear: the ground far outside the fields."""
    if rng.random() < 0.15:
        far = np.array([[1e3, 1e3, limits.detection.ground_z_m]], np.float32)
        return far, np.array([class_id("driveable_ground")], np.uint8), np.ones(1, np.float16)
    n = int(rng.integers(0, 300))
    det = limits.detection
    reach = reach_radius(limits)
    lead = F.make_path(limits, 0.0, 1).lead_x_m
    parts = []
    # anywhere up to a bit past the reach
    parts.append(
        np.stack([rng.uniform(-reach - 3, lead + reach + 3, n), rng.uniform(-reach - 3, reach + 3, n)])
    )
    # on random paths, at random arc lengths/offsets around the fields' edges
    for _ in range(3):
        sign = int(rng.choice([1, -1]))
        path = F.make_path(limits, float(rng.uniform(-1.6, 1.6)), sign)
        line = F.centre_line(path, float(rng.uniform(0.0, reach)), samples=int(rng.integers(2, 40)))
        jitter = rng.normal(0.0, rng.choice([0.01, 0.3, 1.0]), line.shape)
        parts.append((line + jitter).T)
    xy = np.concatenate(parts, axis=1).T
    edges = [det.ground_z_m + h for h in (det.obstacle_min_height_m, det.person_min_height_m)]
    edges += [det.ground_z_m + det.raised_ground_min_height_m, det.ground_z_m + det.max_height_m]
    z = np.where(
        rng.random(len(xy)) < 0.3,
        np.array(edges)[rng.integers(0, 4, len(xy))] + rng.normal(0.0, 1e-3, len(xy)),
        rng.uniform(det.ground_z_m - 0.3, det.ground_z_m + det.max_height_m + 0.5, len(xy)),
    )
    pts = np.column_stack([xy, z])
    labels = rng.choice(LABEL_IDS, len(pts))
    conf = rng.uniform(0.0, 1.0, len(pts))
    conf[rng.random(len(pts)) < 0.05] = np.nan
    if len(pts) and rng.random() < 0.5:  # exact duplicates with other labels: ties in s
        dup = rng.integers(0, len(pts), max(1, len(pts) // 10))
        pts = np.concatenate([pts, pts[dup]])
        labels = np.concatenate([labels, rng.choice(LABEL_IDS, len(dup))])
        conf = np.concatenate([conf, conf[dup]])
    pts = pts.astype((np.float32, np.float32, np.float64, np.float16)[int(rng.integers(0, 4))])
    labels = labels.astype((np.uint8, np.uint8, np.int64, np.uint16)[int(rng.integers(0, 4))])
    conf = conf.astype((np.float16, np.float32)[int(rng.integers(0, 2))])
    return pts, labels, conf


def malformed(rng: np.random.Generator, pts, labels, conf) -> tuple:
    kind = int(rng.integers(0, 12))
    if kind == 0 and len(pts):
        pts = pts.copy()
        pts[rng.integers(0, len(pts))] = np.nan
    elif kind == 1 and len(pts):
        pts = pts.copy()
        pts[rng.integers(0, len(pts)), 2] = np.inf
    elif kind == 2:
        pts = pts[:, :2]
    elif kind == 3:
        labels = labels[:-1]
    elif kind == 4:
        conf = np.concatenate([conf, conf[:1]])
    elif kind == 5:
        pts = pts.reshape(-1)
    elif kind == 6:
        labels = labels.astype(np.float32)
    elif kind == 7:
        labels = np.full(len(labels), 300, np.uint16)
    elif kind == 8:
        labels = np.full(len(labels), -1, np.int64)
    elif kind == 9:
        pts, labels, conf = pts[:0], labels[:0], conf[:0]  # empty: well formed, no evidence
    elif kind == 10:
        labels = None  # not an array at all: an exception, FAULT
    return pts, labels, conf


def random_sensors(rng: np.random.Generator, limits: SafetyLimits) -> dict[str, policy.SensorInput]:
    sensors = {}
    for name in limits.sensors:
        if rng.random() < 0.05:
            continue  # none yet from this sensor
        pts, labels, conf = random_cloud(rng, limits)
        if rng.random() < 0.25:
            pts, labels, conf = malformed(rng, pts, labels, conf)
        age_ms = float(rng.choice([rng.uniform(0, 200), rng.uniform(-80, 400)]))
        sensors[name] = policy.SensorInput(
            pts, labels, conf, NOW - int(age_ms * MS), bool(rng.random() < 0.95)
        )
    return sensors


def random_vehicle(rng: np.random.Generator, limits: SafetyLimits) -> policy.VehicleInput | None:
    if rng.random() < 0.03:
        return None
    top = limits.fields.speed_bands_mps[-1]
    speed = float(rng.choice([rng.uniform(0, top), rng.uniform(-top, 1.2 * top), 0.0, top]))
    max_steer = limits.truck.max_steering_angle_rad
    straight = math.atan(F.STRAIGHT_CURVATURE_1PM * limits.truck.wheelbase_m)
    steer = float(
        rng.choice(
            [
                rng.uniform(-max_steer, max_steer),
                rng.choice([-1, 1]) * max_steer,
                rng.choice([-1, 1]) * straight * rng.uniform(0.5, 1.5),
                rng.uniform(-3.2, 3.2),  # outside the configured range: still exact
                0.0,
            ]
        )
    )
    if rng.random() < 0.02:
        speed = math.nan
    direction = Direction(int(rng.choice([d.value for d in Direction])))
    return policy.VehicleInput(speed, steer, direction, NOW - int(rng.uniform(0, 120) * MS), True)


def scenario(seed: int):
    rng = np.random.default_rng(seed)
    limits = random_limits(rng)
    sensors = random_sensors(rng, limits)
    cycles = [
        (
            random_vehicle(rng, limits),
            STATES[int(rng.integers(0, len(STATES)))],
            int(rng.integers(0, 40)) * MS,
        )
        for _ in range(6)
    ]
    return limits, sensors, cycles


def mismatches(seeds) -> int:
    """Decisions that differ between the memoised path (one SensorInput per message, decided on several
    cycles with other vehicle states) and the uncached one."""
    bad = 0
    for seed in seeds:
        limits, sensors, cycles = scenario(seed)
        for vehicle, state, dt in cycles:
            inputs = policy.Inputs(sensors, vehicle)
            cached = policy.decide(inputs, state, limits, NOW + dt)
            with uncached():
                fresh = {n: dataclasses.replace(s) for n, s in sensors.items()}  # no memo either
                ref = policy.decide(policy.Inputs(fresh, vehicle), state, limits, NOW + dt)
            bad += bits(cached) != bits(ref)
    return bad


# ---- equivalence -------------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_cached_decision_equals_uncached_bit_for_bit(seed):
    assert mismatches([seed]) == 0


def test_equivalence_over_fixed_seeds_sees_every_outcome():
    """The random scenes are not vacuous: they reach every state and the field, fault and input reasons."""
    seen_states, seen_reasons = set(), Reason(0)
    for seed in range(150):
        limits, sensors, cycles = scenario(seed)
        for vehicle, state, dt in cycles:
            d, _ = policy.decide(policy.Inputs(sensors, vehicle), state, limits, NOW + dt)
            seen_states.add(d.state)
            seen_reasons |= d.reason
    assert mismatches(range(150)) == 0
    assert seen_states == set(SafetyState)
    for bit in (
        Reason.OBSTACLE_STOP,
        Reason.OBSTACLE_SLOW,
        Reason.PERSON_STOP,
        Reason.PERSON_SLOW,
        Reason.INVALID_INPUT,
        Reason.INTERNAL_ERROR,
        Reason.OVERSPEED,
    ):
        assert seen_reasons & bit, bit


ORIGINAL_REACH, ORIGINAL_HEIGHT, ORIGINAL_PREFILTER = policy._reach, policy._height_band, policy._prefilter


def _first_band_reach(limits):
    """Too tight: the reach of the slowest band."""
    one = limits.model_copy(
        update={
            "fields": limits.fields.model_copy(update={"speed_bands_mps": [limits.fields.speed_bands_mps[0]]})
        }
    )
    return ORIGINAL_REACH(one)


@pytest.mark.parametrize(
    "mutant",
    [
        pytest.param(("_reach", _first_band_reach), id="slowest-band-reach"),
        pytest.param(
            ("_reach", lambda lim: (F.make_path(lim, 0, -1).lead_x_m, *ORIGINAL_REACH(lim)[1:])),
            id="no-reverse",
        ),
        pytest.param(("_reach", lambda lim: ORIGINAL_REACH(lim)[:2] + (lim.truck.width_m,)), id="narrow"),
        pytest.param(
            ("_height_band", lambda lim: (ORIGINAL_HEIGHT(lim)[0] + 2e-3, ORIGINAL_HEIGHT(lim)[1])),
            id="height",
        ),
        pytest.param(("order", None), id="order"),
    ],
)
def test_harness_catches_a_prefilter_that_hides_points(mutant):
    """Each deliberately wrong prefilter makes the equivalence harness fail: it can fail."""
    name, fn = mutant
    with pytest.MonkeyPatch.context() as mp:
        if name == "order":
            original = policy._prefilter

            def reversed_prefilter(sensor, limits):
                r = original(sensor, limits)
                return policy.SensorInput(
                    r.points_xyz_m[::-1], r.labels[::-1], r.confidence[::-1], r.stamp_ns, r.valid
                )

            mp.setattr(policy, "_prefilter", reversed_prefilter)
        else:
            # only the prefilter gets the wrong figure: the per-cycle code keeps the right one
            mp.setattr(
                policy,
                "_prefilter",
                _prefilter_with(**{name: fn}),
            )
        assert mismatches(range(150)) > 0


def _prefilter_with(**overrides):
    def prefilter(sensor, limits):
        with pytest.MonkeyPatch.context() as inner:
            for attr, fn in overrides.items():
                inner.setattr(policy, attr, fn)
            return ORIGINAL_PREFILTER(sensor, limits)

    return prefilter


# ---- the memo is used, and renewed -------------------------------------------------------------------


def _scan(points, stamp=NOW - 50 * MS):
    pts = np.array([p[:3] for p in points], np.float32).reshape(-1, 3)
    labels = np.array([p[3] for p in points], np.uint8)
    return policy.SensorInput(pts, labels, np.full(len(points), 0.9, np.float16), stamp, True)


@pytest.fixture
def calls(monkeypatch):
    counts = {"well_formed": [], "prefilter": [], "hits_points": []}
    well_formed, prefilter, sensor_hits = policy._well_formed, policy._prefilter, policy._sensor_hits

    def count_wf(sensor):
        counts["well_formed"].append(id(sensor))
        return well_formed(sensor)

    def count_pf(sensor, limits):
        counts["prefilter"].append(id(sensor))
        return prefilter(sensor, limits)

    def count_hits(sensor, *args):
        counts["hits_points"].append(len(sensor.points_xyz_m))
        return sensor_hits(sensor, *args)

    monkeypatch.setattr(policy, "_well_formed", count_wf)
    monkeypatch.setattr(policy, "_prefilter", count_pf)
    monkeypatch.setattr(policy, "_sensor_hits", count_hits)
    return counts


OBJECT = class_id("object")
FAR = [(40.0, 30.0, 1.0, OBJECT), (-30.0, 0.0, 1.0, OBJECT), (3.0, 0.0, 9.0, OBJECT)]  # beyond any field


def test_per_message_work_runs_once_per_message_and_again_on_a_new_one(calls):
    front, rear = _scan(FAR), _scan(FAR + [(20.0, 0.0, 1.0, OBJECT)])
    sensors = {"front": front, "rear_down": rear}
    rng = np.random.default_rng(1)
    state = policy.PolicyState(SafetyState.DRIVE, policy.NONE)
    for k in range(10):  # 10 cycles (200 ms), the vehicle moving and steering: one message each
        v = policy.VehicleInput(
            float(rng.uniform(0, 2)),
            float(rng.uniform(-1.3, 1.3)),
            Direction.FORWARD,
            NOW + k * 20 * MS,
            True,
        )
        _, state = policy.decide(policy.Inputs(dict(sensors), v), state, DEFAULT, NOW + k * 20 * MS)
    assert sorted(calls["well_formed"]) == sorted([id(front), id(rear)])
    assert sorted(calls["prefilter"]) == sorted([id(front), id(rear)])
    assert set(calls["hits_points"]) == {0}  # nothing that can ever count reached the per-cycle code
    assert state.state is SafetyState.DRIVE

    # a new message from one sensor, with an obstacle in the stop field: worked out once, and counted
    calls["well_formed"].clear(), calls["prefilter"].clear()
    front2 = _scan(FAR + [(3.2, 0.0, 0.5, OBJECT)] * 3, stamp=NOW + 150 * MS)
    sensors["front"] = front2
    t = NOW + 200 * MS  # the rear message is still fresh, and still memoised
    v = policy.VehicleInput(1.0, 0.0, Direction.FORWARD, t, True)
    for k in range(10):
        d, state = policy.decide(policy.Inputs(dict(sensors), v), state, DEFAULT, t + k * MS)
        assert d.state is SafetyState.STOP and d.reason & Reason.OBSTACLE_STOP
    assert calls["well_formed"] == [id(front2)] and calls["prefilter"] == [id(front2)]

    # other limits (a reloaded config): the prefilter again, validity is the message's alone
    calls["well_formed"].clear(), calls["prefilter"].clear()
    other = SafetyLimits(release={"hysteresis_m": 0.5})
    for k in range(5):
        policy.decide(policy.Inputs(dict(sensors), v), state, other, t + k * MS)
    assert calls["well_formed"] == []
    assert sorted(calls["prefilter"]) == sorted([id(front2), id(rear)])


def test_a_clear_message_after_an_obstacle_is_not_hidden_by_the_memo(calls):
    v = policy.VehicleInput(0.0, 0.0, Direction.STANDSTILL, NOW, True)
    blocked = _scan([(3.5, 0.0, 0.5, OBJECT)] * 3)
    d, _ = policy.decide(
        policy.Inputs({"front": blocked, "rear_down": blocked}, v), policy.INITIAL_STATE, DEFAULT, NOW
    )
    assert d.reason & Reason.OBSTACLE_STOP
    clear = _scan([])
    d, _ = policy.decide(
        policy.Inputs({"front": clear, "rear_down": clear}, v), policy.INITIAL_STATE, DEFAULT, NOW
    )
    assert not d.reason & Reason.OBSTACLE_STOP
    d, _ = policy.decide(
        policy.Inputs({"front": blocked, "rear_down": clear}, v), policy.INITIAL_STATE, DEFAULT, NOW
    )
    assert d.reason & Reason.OBSTACLE_STOP  # the first message's memo is still its own


def test_malformed_message_fails_to_stop_on_every_cycle_and_exceptions_are_not_memoised(calls):
    v = policy.VehicleInput(1.0, 0.0, Direction.FORWARD, NOW, True)
    nan = _scan([(3.2, 0.0, 0.5, OBJECT)])
    nan.points_xyz_m[0, 0] = np.nan  # before any decision: the message as received
    good = _scan([])
    for _ in range(5):
        d, s = policy.decide(
            policy.Inputs({"front": nan, "rear_down": nan}, v), policy.INITIAL_STATE, DEFAULT, NOW
        )
        assert d.state is SafetyState.STOP and d.reason & Reason.INVALID_INPUT and s.state is SafetyState.STOP
    assert calls["well_formed"].count(id(nan)) == 1 and calls["prefilter"] == []
    broken = dataclasses.replace(good, labels=None)  # raises in the validity check: FAULT, every time
    for _ in range(3):
        d, _ = policy.decide(
            policy.Inputs({"front": broken, "rear_down": good}, v), policy.INITIAL_STATE, DEFAULT, NOW
        )
        assert d.state is SafetyState.FAULT and d.reason == Reason.INTERNAL_ERROR
    assert calls["well_formed"].count(id(broken)) == 3
    # an invalid or future message is never checked or prefiltered at all
    invalid = dataclasses.replace(broken, valid=False)
    future = dataclasses.replace(broken, stamp_ns=NOW + 100 * MS)
    d, _ = policy.decide(
        policy.Inputs({"front": invalid, "rear_down": future}, v), policy.INITIAL_STATE, DEFAULT, NOW
    )
    assert d.state is SafetyState.STOP and d.reason & Reason.INVALID_INPUT
    assert id(invalid) not in calls["well_formed"] and id(future) not in calls["well_formed"]


def test_reach_is_derived_from_the_config():
    lim = DEFAULT
    x_min, x_max, y_abs = policy._reach(lim)
    widest = F.field_set(lim.fields.speed_bands_mps[-1], lim).person_slow.grown(lim.release.hysteresis_m)
    r = widest.length_m + widest.half_width_m
    front = lim.truck.wheelbase_m + lim.truck.front_overhang_m
    assert x_max > front + r and x_min < -lim.truck.rear_overhang_m - r and y_abs > r
    assert x_max < front + r + 0.2 and y_abs < r + 0.2  # the margin is small
    longer = SafetyLimits(fields={"speed_bands_mps": [0.5, 1.0, 1.5, 2.0, 3.0]})
    assert policy._reach(longer)[1] > x_max  # a faster last band reaches further
