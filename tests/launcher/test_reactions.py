"""Scripted intrusions and the reaction to them (services/launcher/reactions.py): pure, no processes."""

from __future__ import annotations

import pytest

from forksense.contracts.messages import SafetyState
from forksense.scenario import Scenario
from services.launcher import reactions as R
from services.safety import fields as F
from services.safety.config import SafetyLimits

LIMITS = SafetyLimits()
DRIVE, STOP = int(SafetyState.SAFETY_STATE_DRIVE), int(SafetyState.SAFETY_STATE_STOP)
EPOCH = 1_000_000_000_000_000_000  # ns: the scenario's t = 0
PERIOD = 100_000_000


def scenario(actors: list[dict]) -> Scenario:
    route = {"waypoints_m": [[0, 0], [100, 0]], "planned_speed_mps": 1.0}
    return Scenario.model_validate(
        {"name": "t", "yard": {"procedural": False}, "route": route, "actors": actors}
    )


def approach(speed: float = 0.4, seconds: float = 20.0, hz: float = 50.0) -> list[R.PoseSample]:
    """The truck driving along +x from the origin at `speed`, poses at `hz`."""
    n = int(seconds * hz)
    return [R.PoseSample(EPOCH + int(i / hz * 1e9), speed * i / hz, 0.0, 0.0, speed, 0.0) for i in range(n)]


def person_at(x: float, lateral: float) -> dict:
    return {"kind": "person", "path": [{"route_s_m": x, "lateral_m": lateral}]}


def test_a_standing_person_in_the_lane_is_one_intrusion_at_the_field_edge():
    hits = R.intrusions(scenario([person_at(6.0, 0.0)]), EPOCH, approach(), LIMITS)
    assert len(hits) == 1 and hits[0].person == 0
    fs = F.field_set(LIMITS.fields.speed_bands_mps[0], LIMITS)  # 0.4 m/s: the first band
    lead = LIMITS.truck.wheelbase_m + LIMITS.truck.front_overhang_m
    x_truck = 0.4 * (hits[0].t_ns - EPOCH) / 1e9
    gap = 6.0 - R.PERSON_RADIUS_M - (x_truck + lead)  # field length when the disc's edge met it
    assert gap == pytest.approx(fs.person_stop.length_m, abs=0.4 * 0.02 + 1e-6)


def test_a_person_beside_the_lane_is_no_intrusion():
    half = F.field_set(0.5, LIMITS).person_stop.half_width_m
    off = half + R.PERSON_RADIUS_M + 0.2
    assert R.intrusions(scenario([person_at(6.0, off)]), EPOCH, approach(), LIMITS) == []
    assert len(R.intrusions(scenario([person_at(6.0, off - 0.4)]), EPOCH, approach(), LIMITS)) == 1


def test_a_pacing_person_intrudes_at_each_crossing_in_reach():
    pacing = {
        "kind": "person",
        "path": [{"route_s_m": 4.0, "lateral_m": -4.0}, {"route_s_m": 4.0, "lateral_m": 4.0}],
        "speed_mps": 2.0,
        "loop": True,
    }
    parked = [R.PoseSample(EPOCH + int(i * 2e7), 0.0, 0.0, 0.0, 0.0, 0.0) for i in range(1000)]  # 20 s
    hits = R.intrusions(scenario([pacing]), EPOCH, parked, LIMITS)
    # lead face at 2.8 m, band-0 person stop field 2.0 m long: x = 4 m is inside; 8 m there and back = 4 s
    assert len(hits) == 5
    assert [round((h.t_ns - EPOCH) / 1e9) for h in hits] == [1, 5, 9, 13, 17]


def test_reaction_counts_from_the_first_capture_after_the_intrusion():
    hit = R.Intrusion(EPOCH + 1_234_000_000, 0)
    capture = R.first_capture_ns(hit.t_ns, PERIOD, phase_lock=True)
    assert capture == EPOCH + 1_300_000_000
    assert R.first_capture_ns(hit.t_ns, PERIOD, phase_lock=False) == hit.t_ns
    cmds = [R.CommandSample(EPOCH + int(t * 1e9), DRIVE, "none") for t in (1.0, 1.2, 1.4)]
    cmds.append(R.CommandSample(EPOCH + 1_620_000_000, STOP, "PERSON_STOP"))
    got = R.reaction(hit, cmds, capture, t0_ns=EPOCH)
    assert got == {
        "t_s": 1.234,
        "person": 0,
        "cause": "PERSON_STOP",
        "capture_to_stop_ms": 320.0,
        "stopped_before": False,
    }


def test_a_stop_in_force_counts_zero_and_no_stop_counts_none():
    hit = R.Intrusion(EPOCH + 1_000_000_000, 1)
    held = [R.CommandSample(EPOCH + 900_000_000, STOP, "OBSTACLE_STOP")]
    got = R.reaction(hit, held, hit.t_ns, EPOCH)
    assert got["stopped_before"] and got["capture_to_stop_ms"] == 0.0 and got["cause"] == "OBSTACLE_STOP"
    late = [R.CommandSample(EPOCH + int(20e9), STOP, "PERSON_STOP")]  # beyond WINDOW_S
    got = R.reaction(hit, [R.CommandSample(EPOCH, DRIVE, "none"), *late], hit.t_ns, EPOCH)
    assert got["capture_to_stop_ms"] is None and got["cause"] == "none"


def test_reactions_skip_intrusions_before_the_first_command_and_summarise():
    sc = scenario([person_at(6.0, 0.0)])
    poses = approach()
    hit_t = R.intrusions(sc, EPOCH, poses, LIMITS)[0].t_ns
    stop_at = R.first_capture_ns(hit_t, PERIOD, True) + 250_000_000
    cmds = [R.CommandSample(EPOCH, DRIVE, "none"), R.CommandSample(stop_at, STOP, "PERSON_STOP")]
    entries = R.reactions(sc, EPOCH, poses, cmds, LIMITS, PERIOD, True, EPOCH)
    assert [e["capture_to_stop_ms"] for e in entries] == [250.0]
    assert (
        R.reactions(sc, EPOCH, poses, [R.CommandSample(hit_t + 1, DRIVE, "none")], LIMITS, PERIOD, True, 0)
        == []
    )
    stats = R.reaction_stats([*entries, {**entries[0], "capture_to_stop_ms": 0.0, "stopped_before": True}])
    assert stats == {
        "intrusions": 2,
        "stopped_before": 1,
        "no_stop": 0,
        "capture_to_stop_ms": {"p50": 250.0, "p99": 250.0, "max": 250.0, "n": 1},
    }


def test_vehicle_summary_is_top_speed_and_path_length():
    poses = approach(speed=0.5, seconds=4.0)
    got = R.vehicle_summary(poses)
    assert got["max_speed_mps"] == 0.5 and got["distance_m"] == pytest.approx(0.5 * (4.0 - 0.02), abs=1e-6)
    assert R.vehicle_summary([]) == {"max_speed_mps": 0.0, "distance_m": 0.0}
