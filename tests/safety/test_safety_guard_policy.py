"""policy.decide with the geometric guard: Frames clear a sector, labels only add restriction.

Every numbered finding of the hardening issue that the pure policy can show is a test here giving a
restrictive outcome (the glue's are in test_safety_service_glue.py)."""

from __future__ import annotations

import numpy as np
import pytest
from guard_scenes import FRONT_MOUNT, REAR_MOUNT, Scene, render, render_rear

from forksense.can.dbc import Direction, Reason, SafetyState
from forksense.contracts.classes import class_id
from services.safety import fields as F
from services.safety import policy
from services.safety.config import SafetyLimits, SensorCover

NOW = 80_000_000_000
MS = 1_000_000
LIMITS = SafetyLimits(
    sensors={
        "front": SensorCover(sectors=["forward"], guard=FRONT_MOUNT),
        "rear_down": SensorCover(sectors=["reverse"], guard=REAR_MOUNT),
    }
)
DRIVING = policy.PolicyState(SafetyState.DRIVE, policy.NONE)
GROUND = class_id("driveable_ground")
PERSON = class_id("person")
PERSON_BOX = (4.6, 4.9, -0.2, 0.2, 0.0, 1.8)  # 1.8 m ahead of the front face (2.8 m)


def frames(front: Scene | None = None, rear: Scene | None = None, age_ms: float = 50.0, columns: int = 512):
    out = {}
    for name, scene, fn in (("front", front, render), ("rear_down", rear, render_rear)):
        xyz, valid = fn(scene or Scene(), columns=columns)
        out[name] = policy.FrameInput(xyz, valid, NOW - int(age_ms * MS), True)
    return out


def labelled(points, label: int, age_ms: float = 50.0) -> dict[str, policy.SensorInput]:
    pts = np.array(points, np.float32).reshape(-1, 3)
    n = len(pts)
    seg = policy.SensorInput(
        pts, np.full(n, label, np.uint8), np.full(n, 0.99, np.float16), NOW - int(age_ms * MS), True
    )
    return {"front": seg, "rear_down": seg}


def vehicle(speed=1.0, steer=0.0, direction=Direction.FORWARD) -> policy.VehicleInput:
    return policy.VehicleInput(speed, steer, direction, NOW - 5 * MS, True)


def decide(inputs: policy.Inputs, state=DRIVING, limits=LIMITS, now=NOW):
    return policy.decide(inputs, state, limits, now)


FAR = [(30.0, 30.0, 0.0)]


def test_clear_yard_drives_and_stale_labels_are_reported_not_stopped():
    d, _ = decide(policy.Inputs(labelled(FAR, GROUND), vehicle(), frames=frames()))
    assert d.state is SafetyState.DRIVE and d.reason == policy.NONE
    d, _ = decide(policy.Inputs({}, vehicle(), frames=frames()))  # no network at all: geometry alone
    assert d.state is SafetyState.DRIVE and d.reason == Reason.SEMANTICS_STALE


def test_a_box_stops_the_truck_whatever_the_labels_say():
    box = Scene(boxes=[(3.6, 3.9, -0.3, 0.3, 0.0, 0.6)])
    for segs in ({}, labelled(FAR, GROUND), labelled([(3.7, 0.0, 0.3)] * 20, GROUND)):
        d, _ = decide(policy.Inputs(segs, vehicle(), frames=frames(box)))
        assert d.state is SafetyState.STOP and d.reason & Reason.OBSTACLE_STOP, segs.keys()
        assert d.nearest_obstacle_m is not None and d.nearest_obstacle_m < 1.2


def test_stale_labels_make_every_obstacle_a_possible_person():
    """A person-sized thing inside the person stop field but beyond the obstacle stop field: with fresh
    labels that say nothing it is an obstacle (SLOW); with stale ones it is a possible person (STOP);
    with a fresh person label it is a person (STOP)."""
    fs = F.field_set(1.0, LIMITS)
    assert fs.obstacle_stop.length_m < 1.8 < fs.person_stop.length_m
    scene = frames(Scene(boxes=[PERSON_BOX]))
    fresh, _ = decide(policy.Inputs(labelled(FAR, GROUND), vehicle(), frames=scene))
    stale, _ = decide(policy.Inputs(labelled(FAR, GROUND, age_ms=300), vehicle(), frames=scene))
    person, _ = decide(policy.Inputs(labelled([(4.7, 0.0, 1.0)] * 3, PERSON), vehicle(), frames=scene))
    assert fresh.state is SafetyState.SLOW and fresh.reason & Reason.OBSTACLE_SLOW
    assert stale.state is SafetyState.STOP and stale.reason & Reason.PERSON_STOP
    assert stale.reason & Reason.SEMANTICS_STALE and stale.nearest_person_m is not None
    assert person.state is SafetyState.STOP and person.reason & Reason.PERSON_STOP


def test_a_dock_edge_ahead_is_an_obstacle():
    """The edge 2.2 m ahead of the front face: in the 2 m/s stop field (3.7 m). The roof sensor sees no
    ground within 2.3 m of itself (0.8 m ahead of the face): a nearer edge shows only beyond that."""
    d, _ = decide(policy.Inputs({}, vehicle(speed=2.0), frames=frames(Scene(edge_x_m=5.0))))
    assert d.state is SafetyState.STOP and d.reason & Reason.OBSTACLE_STOP


def test_blind_front_sensor_stops_forward_travel():
    f = frames()
    mud = f["front"].valid_mask.copy()
    mud[:, :] = 0
    f["front"] = policy.FrameInput(f["front"].xyz_m, mud, f["front"].stamp_ns, True)
    d, _ = decide(policy.Inputs({}, vehicle(), frames=f))
    assert d.state is SafetyState.STOP
    assert d.reason & Reason.SENSOR_BLIND and d.reason & Reason.SENSOR_UNCOVERED


@pytest.mark.parametrize(
    ("change", "bit"),
    [
        ({"age_ms": 400.0}, Reason.STALE_INPUT),
        ({"valid": False}, Reason.INVALID_INPUT),
        ({"age_ms": -60.0}, Reason.INVALID_INPUT),
    ],
)
def test_a_stale_or_invalid_frame_uncovers_its_sector(change, bit):
    f = frames()
    good = f["front"]
    age = change.get("age_ms", 50.0)
    f["front"] = policy.FrameInput(
        good.xyz_m, good.valid_mask, NOW - int(age * MS), change.get("valid", True)
    )
    d, _ = decide(policy.Inputs(labelled(FAR, GROUND), vehicle(), frames=f))
    assert d.state is SafetyState.STOP and d.reason & bit and d.reason & Reason.SENSOR_UNCOVERED
    d, _ = decide(policy.Inputs(labelled(FAR, GROUND), vehicle(direction=Direction.REVERSE), frames=f))
    assert d.state is SafetyState.SLOW and d.reason & bit  # the rear sensor covers reverse travel


def test_malformed_frame_is_invalid_not_a_fault():
    f = frames()
    f["front"] = policy.FrameInput(np.zeros((3, 4, 8), np.float32), np.zeros((4, 9), np.uint8), NOW, True)
    d, s = decide(policy.Inputs({}, vehicle(), frames=f))
    assert (
        d.state is SafetyState.STOP and d.reason & Reason.INVALID_INPUT and s.state is not SafetyState.FAULT
    )
    with pytest.raises(ValueError):
        policy.prepare_frame(f["front"], "front", LIMITS)
    policy.prepare_frame(f["rear_down"], "rear_down", LIMITS)  # memoised: decide reuses it
    assert "guard" in f["rear_down"]._memo
    policy.prepare_frame(f["rear_down"], "unknown", LIMITS)  # not a configured sensor: nothing


def test_finding_1_zero_point_segmentations_are_never_clear():
    """Both sensors' valid, fresh segmentations without a point: INVALID (labels), and a Frame without a
    return is SENSOR_BLIND (geometry): STOP."""
    empty = policy.SensorInput(
        np.zeros((0, 3), np.float32), np.zeros(0, np.uint8), np.zeros(0, np.float16), NOW, True
    )
    f = frames()
    none = {
        n: policy.FrameInput(x.xyz_m, np.zeros_like(x.valid_mask), x.stamp_ns, True) for n, x in f.items()
    }
    d, _ = decide(policy.Inputs({"front": empty, "rear_down": empty}, vehicle(), frames=none))
    assert (
        d.state is SafetyState.STOP and d.reason & Reason.SENSOR_BLIND and d.reason & Reason.SEMANTICS_STALE
    )


def test_finding_2_ground_labels_at_person_height_are_obstacles():
    person_as_ground = labelled([(4.0, 0.0, z) for z in np.linspace(1.0, 1.5, 10)], GROUND)
    d, _ = decide(policy.Inputs(person_as_ground, vehicle(), frames=frames(Scene(boxes=[PERSON_BOX]))))
    assert d.state is SafetyState.STOP
    legacy = SafetyLimits()  # sensors without a guard: the labels alone, and they still cannot clear it
    d, _ = decide(policy.Inputs(person_as_ground, vehicle()), limits=legacy)
    assert d.state is SafetyState.STOP and d.reason & Reason.OBSTACLE_STOP


@pytest.mark.parametrize("steer", [1.35, 1.55, -1.55])
def test_finding_5_an_angle_beyond_the_maximum_is_restrictive(steer):
    d, _ = decide(policy.Inputs({}, vehicle(steer=steer), frames=frames()))
    assert d.state is SafetyState.STOP and d.reason & Reason.VEHICLE_STATE_BAD


def test_finding_5_fields_cover_the_angles_reachable_during_the_reaction_time():
    """An obstacle on the arc of 0.6 rad, reported angle 1.0 rad: 0.6 rad is reachable within T at the
    truck's steering rate, so the envelope covers it; with a rate of 0 only the 1.0 rad arc counts."""
    fixed = SafetyLimits(
        **{**LIMITS.model_dump(), "truck": {**LIMITS.truck.model_dump(), "max_steering_rate_radps": 0.0}}
    )
    assert LIMITS.truck.max_steering_rate_radps * LIMITS.reaction.reaction_time_s > 0.4
    x, y = F.centre_line(F.make_path(LIMITS, 0.6, 1), 2.2, samples=2)[-1]
    s, d = F.path_coordinates(F.make_path(LIMITS, 1.0, 1), np.array([x]), np.array([y]))
    # fresh labels (nothing a person): the box is an obstacle, the obstacle fields' half width counts
    assert d[0] > F.field_set(1.0, LIMITS).obstacle_slow.half_width_m + 0.2  # off the reported arc
    scene = frames(Scene(boxes=[(x - 0.15, x + 0.15, y - 0.15, y + 0.15, 0.0, 0.8)]))
    segs = labelled(FAR, GROUND)
    d_env, _ = decide(policy.Inputs(segs, vehicle(speed=1.0, steer=1.0), frames=scene))
    d_fix, _ = decide(policy.Inputs(segs, vehicle(speed=1.0, steer=1.0), frames=scene), limits=fixed)
    assert d_env.state >= SafetyState.SLOW and d_fix.state is SafetyState.DRIVE


def test_steering_envelope_paths_stay_within_the_truck_maximum():
    v = vehicle(steer=1.3)
    fs = F.field_set(1.0, LIMITS)
    angles = policy._envelope(v, fs, LIMITS)
    assert max(angles) <= 1.3 + 1e-9 and min(angles) < 1.3 and len(angles) >= 2
    top = policy.VehicleInput(0.0, 1.3, Direction.STANDSTILL, NOW, True)
    limits = SafetyLimits(truck={"max_steering_angle_rad": 1.3, "max_steering_rate_radps": 0.0})
    assert policy._envelope(top, fs, limits) == [1.3]


def test_hazard_cells_trigger_a_field_on_their_own():
    limits = SafetyLimits(
        **{**LIMITS.model_dump(), "detection": {**LIMITS.detection.model_dump(), "min_points_obstacle": 50}}
    )
    d, _ = decide(policy.Inputs({}, vehicle(speed=2.0), frames=frames(Scene(edge_x_m=5.0))), limits=limits)
    assert d.state is SafetyState.STOP and d.reason & Reason.OBSTACLE_STOP


def test_guard_scan_is_memoised_per_frame_and_limits():
    f = frames()
    inputs = policy.Inputs({}, vehicle(), frames=f)
    decide(inputs)
    first = f["front"]._memo["guard"]
    decide(inputs)
    assert f["front"]._memo["guard"] is first
    other = SafetyLimits(**LIMITS.model_dump())
    decide(inputs, limits=other)
    assert f["front"]._memo["guard"] is not first


def test_standstill_needs_both_sectors_and_reports_ages():
    d, _ = decide(
        policy.Inputs({}, vehicle(speed=0.0, direction=Direction.STANDSTILL), frames=frames(age_ms=120))
    )
    assert d.state is SafetyState.DRIVE and d.perception_age_ms == pytest.approx(120.0)
    only_front = {"front": frames()["front"]}
    d, _ = decide(policy.Inputs({}, vehicle(speed=0.0, direction=Direction.STANDSTILL), frames=only_front))
    assert d.state is SafetyState.STOP and d.reason & Reason.NO_INPUT and d.reason & Reason.SENSOR_UNCOVERED


def test_manual_person_release_stays_until_a_reset_at_standstill():
    manual = SafetyLimits(
        **{**LIMITS.model_dump(), "release": {**LIMITS.release.model_dump(), "person_release": "manual"}}
    )
    labels = labelled([(4.0, 0.0, 1.0)] * 3, PERSON)
    d, s = decide(
        policy.Inputs(labels, vehicle(), frames=frames(Scene(boxes=[(3.9, 4.1, -0.2, 0.2, 0.0, 1.8)]))),
        limits=manual,
    )
    assert d.state is SafetyState.STOP and d.reason & Reason.PERSON_STOP
    clear, clear_frames = labelled(FAR, GROUND), frames()  # the clear yard is cast once

    def clear_at(t: int) -> tuple[dict, dict, policy.VehicleInput]:
        """Clear labels and Frames captured 50 ms before t, the truck at standstill."""
        f = {n: policy.FrameInput(x.xyz_m, x.valid_mask, t - 50 * MS, True) for n, x in clear_frames.items()}
        segs = {
            n: policy.SensorInput(x.points_xyz_m, x.labels, x.confidence, t - 50 * MS, True)
            for n, x in clear.items()
        }
        return segs, f, policy.VehicleInput(0.0, 0.0, Direction.STANDSTILL, t - 5 * MS, True)

    t = NOW
    for _ in range(100):  # 2 s of clear inputs: auto would have released after 500 ms
        t += 20 * MS
        segs, f, v = clear_at(t)
        d, s = decide(policy.Inputs(segs, v, frames=f), s, manual, t)
        assert d.state is SafetyState.STOP and d.reason & Reason.PERSON_STOP
    moving = policy.VehicleInput(0.4, 0.0, Direction.FORWARD, t - 5 * MS, True)
    d, s = decide(policy.Inputs(segs, moving, reset_fault=True, frames=f), s, manual, t)
    assert d.state is SafetyState.STOP  # a reset while moving is refused
    d, s = decide(policy.Inputs(segs, v, reset_fault=True, frames=f), s, manual, t)
    assert d.state is SafetyState.STOP and d.reason & Reason.RELEASE_HOLD  # reset: the hold starts
    t += 600 * MS
    segs, f, v = clear_at(t)
    d, s = decide(policy.Inputs(segs, v, frames=f), s, manual, t)
    assert d.state is SafetyState.DRIVE
    assert SafetyLimits().release.person_release == "auto"  # the default


def test_manual_person_latch_still_escalates_to_fault():
    manual = SafetyLimits(
        **{**LIMITS.model_dump(), "release": {**LIMITS.release.model_dump(), "person_release": "manual"}}
    )
    s = policy.PolicyState(SafetyState.STOP, Reason.PERSON_STOP, person_latched=True)
    d, s2 = decide(policy.Inputs({}, None, frames=frames()), s, manual)
    assert (
        d.state is SafetyState.STOP and d.reason & Reason.PERSON_STOP and d.reason & Reason.VEHICLE_STATE_BAD
    )
    bad = policy.SensorInput(np.zeros((1, 3), np.float32), None, np.ones(1, np.float16), NOW, True)  # type: ignore[arg-type]
    broken = policy.Inputs({"front": bad, "rear_down": bad}, vehicle(), frames=frames())
    d, s3 = decide(broken, s, manual)
    assert d.state is SafetyState.FAULT and s3.state is SafetyState.FAULT
