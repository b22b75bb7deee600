"""Mutation testing of the safety policy, its fields and the E2E receiver: a small harness of our own.

Each mutant is one textual change of services/safety/policy.py, services/safety/fields.py or
forksense/can/e2e.py. The mutated module is executed into a fresh module object (for a fields mutant,
the policy is re-executed on top of it) and the oracles below run against it in-process: every row of
tests/safety/expected_outcomes.csv, guard scenes of test_safety_guard_policy.py, hold and clock rules,
and E2E sequences. A mutant is killed when any oracle gives another outcome (or raises). Every mutant
must be killed, or be listed with `equivalent=` and the reason it cannot change an outcome.
Runs in about a minute; the names say what each mutant breaks.
"""

from __future__ import annotations

import sys
import types
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from guard_scenes import FRONT_MOUNT, REAR_MOUNT, Scene, render, render_rear
from safety_table_limits import TABLE_LIMITS
from test_safety_table import NOW, ROWS, inputs, previous

from forksense.can.dbc import Direction, Reason, SafetyState
from forksense.contracts.classes import class_id
from services.safety.config import SafetyLimits, SensorCover

ROOT = Path(__file__).resolve().parents[2]
MS = 1_000_000


@dataclass(frozen=True)
class Mutant:
    name: str
    path: str  # relative to the repository root
    old: str
    new: str
    equivalent: str = ""  # why it cannot change an outcome, for a mutant no oracle can kill


MUTANTS = [
    Mutant(
        "gentle_curve_as_straight",
        "services/safety/fields.py",
        "STRAIGHT_CURVATURE_1PM = 1e-4",
        "STRAIGHT_CURVATURE_1PM = 1e-1",
    ),
    Mutant(
        "no_length_margin", "services/safety/fields.py", "    stop += f.length_margin_m", "    stop += 0.0"
    ),
    Mutant(
        "no_person_lateral_margin",
        "services/safety/fields.py",
        "person_half = half + f.person_lateral_margin_m",
        "person_half = half",
    ),
    Mutant(
        "band_off_by_one",
        "services/safety/fields.py",
        "if abs(speed_mps) <= upper:",
        "if abs(speed_mps) < upper:",
    ),
    Mutant(
        "turn_sign_flipped",
        "services/safety/fields.py",
        "    turn = math.copysign(1.0, path.curvature_1pm) * path.sign  # +1",
        "    turn = -math.copysign(1.0, path.curvature_1pm) * path.sign  # +1",
    ),
    Mutant(
        "field_open_at_the_far_end",
        "services/safety/fields.py",
        "(s <= spec.length_m) & (d <= spec.half_width_m)",
        "(s < spec.length_m) & (d <= spec.half_width_m)",
        equivalent="s == length exactly: the table's points sit 0.02 m inside or outside an edge, "
        "never on it; a float64 arc length equal to a float field length is measure zero",
    ),
    Mutant(
        "escalation_waits",
        "services/safety/policy.py",
        "    if a.level >= state.state:",
        "    if a.level > state.state:",
        equivalent="a.level == state.state: both branches keep the state, and _transition's later "
        "branches give the same PolicyState (release_level >= level == state)",
    ),
    Mutant(
        "hold_shortened",
        "services/safety/policy.py",
        "if now_ns - since >= limits.release.hold_ms * NS_PER_MS:",
        "if now_ns - since >= 0.5 * limits.release.hold_ms * NS_PER_MS:",
    ),
    Mutant(
        "stale_bound_inclusive_wrong_way",
        "services/safety/policy.py",
        "return Reason.STALE_INPUT if age_ms > stale_ms else NONE",
        "return Reason.STALE_INPUT if age_ms > 2 * stale_ms else NONE",
    ),
    Mutant(
        "vehicle_timeout_ignored",
        "services/safety/policy.py",
        "fresh = -w.max_future_ms <= age_ms <= w.vehicle_timeout_ms",
        "fresh = -w.max_future_ms <= age_ms",
    ),
    Mutant(
        "faults_give_drive",
        "services/safety/policy.py",
        "level = SafetyState.SLOW if reason & ~Reason.SEMANTICS_STALE else SafetyState.DRIVE",
        "level = SafetyState.DRIVE",
    ),
    Mutant(
        "min_points_plus_one",
        "services/safety/policy.py",
        "if float(w[F.inside(s, d, spec.grown(g))].sum()) >= k:",
        "if float(w[F.inside(s, d, spec.grown(g))].sum()) > k:",
    ),
    Mutant(
        "person_height_ignored",
        "services/safety/policy.py",
        "person = (role == _PERSON) & (h >= det.person_min_height_m)",
        "person = (role == _PERSON) & (h >= 10.0)",
    ),
    Mutant(
        "stale_labels_no_persons",
        "services/safety/policy.py",
        "persons=not h.semantics_fresh",
        "persons=False",
    ),
    Mutant(
        "blind_is_clear",
        "services/safety/policy.py",
        "return Reason.SENSOR_BLIND if _guard_scan(frame, mount, limits).blind else NONE",
        "return NONE",
    ),
    Mutant(
        "hazards_weigh_one",
        "services/safety/policy.py",
        "np.full(len(scan.hazard_xy), float(limits.detection.min_points_obstacle))",
        "np.ones(len(scan.hazard_xy))",
    ),
    Mutant(
        "e2e_timeout_ignored",
        "forksense/can/e2e.py",
        "now_ns - self.last_seen_ns > self.timeout_ns",
        "now_ns - self.last_seen_ns > 10 * self.timeout_ns",
    ),
    Mutant(
        "e2e_repeat_accepted",
        "forksense/can/e2e.py",
        "        if delta == 0:\n            return E2EStatus.REPEATED\n",
        "        if delta == 99:\n            return E2EStatus.REPEATED\n",
    ),
    Mutant(
        "e2e_big_jump_accepted",
        "forksense/can/e2e.py",
        "if delta > self.max_delta_counter:",
        "if delta > self.max_delta_counter + 5:",
    ),
    Mutant(
        "e2e_sync_run_not_reset",
        "forksense/can/e2e.py",
        "self.run = self.run + 1 if delta == 1 else 1",
        "self.run = self.run + 1",
    ),
]


def _exec(name: str, path: str, source: str, **overrides: object) -> types.ModuleType:
    module = types.ModuleType(name)
    module.__file__ = str(ROOT / path)
    sys.modules[name] = module  # dataclasses look their module up there
    exec(compile(source, str(ROOT / path), "exec"), module.__dict__)  # noqa: S102 -- the harness's job
    module.__dict__.update(overrides)
    return module


def modules(mutant: Mutant | None) -> tuple[types.ModuleType, types.ModuleType]:
    """(policy, e2e) with the mutant applied (None: the real code, to check the oracles themselves)."""
    sources = {
        p: (ROOT / p).read_text()
        for p in ("services/safety/policy.py", "services/safety/fields.py", "forksense/can/e2e.py")
    }
    if mutant is not None:
        assert sources[mutant.path].count(mutant.old) == 1, f"{mutant.name}: the text to mutate is not unique"
        sources[mutant.path] = sources[mutant.path].replace(mutant.old, mutant.new)
    fields = _exec("mutant_fields", "services/safety/fields.py", sources["services/safety/fields.py"])
    policy = _exec(
        "mutant_policy", "services/safety/policy.py", sources["services/safety/policy.py"], F=fields
    )
    e2e = _exec("mutant_e2e", "forksense/can/e2e.py", sources["forksense/can/e2e.py"])
    return policy, e2e


# ---- oracles -------------------------------------------------------------------------------------------
GUARDED = SafetyLimits(
    sensors={
        "front": SensorCover(sectors=["forward"], guard=FRONT_MOUNT),
        "rear_down": SensorCover(sectors=["reverse"], guard=REAR_MOUNT),
    }
)
_FRAMES: dict[str, tuple[np.ndarray, np.ndarray]] = {}


def _frames(policy: types.ModuleType, key: str, scene: Scene) -> dict[str, object]:
    if key not in _FRAMES:
        _FRAMES[key] = render(scene)
        _FRAMES.setdefault("rear", render_rear(Scene()))
    front, rear = _FRAMES[key], _FRAMES["rear"]
    return {
        "front": policy.FrameInput(front[0], front[1], NOW - 50 * MS, True),
        "rear_down": policy.FrameInput(rear[0], rear[1], NOW - 50 * MS, True),
    }


def oracle_table(policy: types.ModuleType, e2e: types.ModuleType) -> list[str]:
    bad = []
    for row in ROWS:
        d, _ = policy.decide(inputs(row), previous(row), TABLE_LIMITS, NOW)
        bits = [b for b in row["expected_bits"].split("|") if b]
        if d.state.name != row["expected_state"] or not all(d.reason & Reason[b] for b in bits):
            bad.append(row["case"])
    return bad


def oracle_guard(policy: types.ModuleType, e2e: types.ModuleType) -> list[str]:
    v = policy.VehicleInput(1.0, 0.0, Direction.FORWARD, NOW - 5 * MS, True)
    far = np.array([[30.0, 30.0, 0.0]], np.float32)
    seg = policy.SensorInput(
        far, np.array([class_id("driveable_ground")], np.uint8), np.ones(1, np.float16), NOW - 50 * MS, True
    )
    old = policy.SensorInput(far, seg.labels, seg.confidence, NOW - 300 * MS, True)
    drive = policy.PolicyState(SafetyState.DRIVE, Reason(0))
    cases: list[tuple[str, dict, dict, SafetyState, Reason]] = [
        (
            "clear",
            {"front": seg, "rear_down": seg},
            _frames(policy, "clear", Scene()),
            SafetyState.DRIVE,
            Reason(0),
        ),
        (
            "box",
            {},
            _frames(policy, "box", Scene(boxes=[(3.6, 3.9, -0.3, 0.3, 0.0, 0.6)])),
            SafetyState.STOP,
            Reason.OBSTACLE_STOP,
        ),
        (
            "stale_person",
            {"front": old, "rear_down": old},
            _frames(policy, "person", Scene(boxes=[(4.6, 4.9, -0.2, 0.2, 0.0, 1.8)])),
            SafetyState.STOP,
            Reason.PERSON_STOP,
        ),
        ("dock", {}, _frames(policy, "dock", Scene(edge_x_m=5.0)), SafetyState.STOP, Reason.OBSTACLE_STOP),
    ]
    bad = []
    for name, segs, frames, state, bit in cases:
        vehicle = (
            v if name != "dock" else policy.VehicleInput(2.0, 0.0, Direction.FORWARD, NOW - 5 * MS, True)
        )
        limits = GUARDED
        if name == "dock":
            limits = SafetyLimits(
                **{
                    **GUARDED.model_dump(),
                    "detection": {**GUARDED.detection.model_dump(), "min_points_obstacle": 1000},
                    # one path: the envelope's paths each count a cell, which would hide its weight
                    "truck": {**GUARDED.truck.model_dump(), "max_steering_rate_radps": 0.0},
                }
            )
        d, _ = policy.decide(policy.Inputs(segs, vehicle, frames=frames), drive, limits, NOW)
        if d.state is not state or (bit and not d.reason & bit):
            bad.append(name)
    blind = {
        n: policy.FrameInput(f.xyz_m, np.zeros_like(f.valid_mask), f.stamp_ns, True)
        for n, f in _frames(policy, "clear", Scene()).items()
    }
    d, _ = policy.decide(policy.Inputs({}, v, frames=blind), drive, GUARDED, NOW)
    if d.state is not SafetyState.STOP or not d.reason & Reason.SENSOR_BLIND:
        bad.append("blind")
    return bad


def oracle_hold(policy: types.ModuleType, e2e: types.ModuleType) -> list[str]:
    far = np.array([[30.0, 30.0, 0.0]], np.float32)
    bad = []
    for hold_left_ms, expected in ((300.0, SafetyState.STOP), (-10.0, SafetyState.DRIVE)):
        clear_since = NOW - int((TABLE_LIMITS.release.hold_ms - hold_left_ms) * MS)
        seg = policy.SensorInput(far, np.array([5], np.uint8), np.ones(1, np.float16), NOW - 50 * MS, True)
        v = policy.VehicleInput(1.0, 0.0, Direction.FORWARD, NOW - 5 * MS, True)
        state = policy.PolicyState(SafetyState.STOP, Reason.OBSTACLE_STOP, clear_since)
        d, _ = policy.decide(policy.Inputs({"front": seg, "rear_down": seg}, v), state, TABLE_LIMITS, NOW)
        if d.state is not expected:
            bad.append(f"hold_{hold_left_ms}")
    v_old = policy.VehicleInput(1.0, 0.0, Direction.FORWARD, NOW - 150 * MS, True)
    d, _ = policy.decide(
        policy.Inputs({"front": seg, "rear_down": seg}, v_old),
        policy.PolicyState(SafetyState.DRIVE, Reason(0)),
        TABLE_LIMITS,
        NOW,
    )
    if d.state is not SafetyState.STOP:
        bad.append("vehicle_timeout")
    return bad


def oracle_e2e(policy: types.ModuleType, e2e: types.ModuleType) -> list[str]:
    def frame(c: int) -> bytes:
        return e2e.protect(0x1101, e2e.with_counter(bytes([0, 0xA0, 0, 0x10, 0x20, 0x30, 0x40, 0x50]), c))

    def run(seq: list[tuple[int, int]]) -> list[str]:
        rx = e2e.E2EReceiver(data_id=0x1101, length=8, timeout_ns=100 * MS)
        return [rx.receive(frame(c), t * MS).value for c, t in seq]

    expected = {
        "sync": ([(0, 0), (1, 20), (2, 40), (3, 60)], ["initial", "sync", "ok", "ok"]),
        "repeat": ([(0, 0), (1, 20), (2, 40), (2, 60)], ["initial", "sync", "ok", "repeated"]),
        "jump": (
            [(0, 0), (1, 20), (2, 40), (9, 60), (10, 80), (12, 100), (13, 120), (14, 140)],
            ["initial", "sync", "ok", "wrong_sequence", "sync", "sync", "sync", "ok"],
        ),
        "timeout": ([(0, 0), (1, 20), (2, 40), (3, 300)], ["initial", "sync", "ok", "initial"]),
    }
    return [name for name, (seq, want) in expected.items() if run(seq) != want]


ORACLES: list[Callable[[types.ModuleType, types.ModuleType], list[str]]] = [
    oracle_table,
    oracle_guard,
    oracle_hold,
    oracle_e2e,
]


def killed_by(mutant: Mutant | None) -> list[str]:
    try:
        policy, e2e = modules(mutant)
        return [f"{o.__name__}:{case}" for o in ORACLES for case in o(policy, e2e)]
    except Exception as exc:  # noqa: BLE001 -- a mutant that crashes an oracle is killed
        return [f"raised {type(exc).__name__}: {exc}"]


def test_the_oracles_pass_on_the_real_code():
    assert killed_by(None) == []


@pytest.mark.parametrize("mutant", MUTANTS, ids=[m.name for m in MUTANTS])
def test_every_mutant_is_killed_or_listed_as_equivalent(mutant):
    killers = killed_by(mutant)
    if mutant.equivalent:
        assert not killers, (
            f"{mutant.name} is listed as equivalent but killed by {killers[:3]}: drop the listing"
        )
    else:
        assert killers, f"mutant {mutant.name} survives every oracle"
