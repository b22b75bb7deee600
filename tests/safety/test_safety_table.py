"""services/safety/policy.decide against tests/safety/expected_outcomes.csv (computed by hand)."""

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from safety_table_limits import BACK_FACE_X_M, FRONT_FACE_X_M, TABLE_LIMITS, WHEELBASE_M

from forksense.can.dbc import Direction, Reason, SafetyState
from forksense.contracts.classes import class_id
from services.safety import policy

NOW = 50_000_000_000
MS = 1_000_000
ROWS = [
    r
    for r in csv.DictReader(
        line for line in (Path(__file__).parent / "expected_outcomes.csv").open() if not line.startswith("#")
    )
]


def place(row: dict) -> tuple[float, float]:
    """Vehicle-frame (x, y) of the table's point: own geometry, independent of services/safety/fields.py."""
    a, b = float(row["s_or_x_m"]), float(row["d_or_y_m"])
    if row["frame"] == "vehicle":
        return a, b
    sign = -1.0 if row["direction"] == "REVERSE" else 1.0
    lead = FRONT_FACE_X_M if sign > 0 else BACK_FACE_X_M
    steer = float(row["steer_rad"])
    if steer == 0.0:
        return lead + sign * a, b
    radius = WHEELBASE_M / math.tan(steer)  # centre of rotation (wheelbase, radius), left of the truck if > 0
    cx, cy = WHEELBASE_M, radius
    rho = math.hypot(lead - cx, cy)
    start = math.atan2(-cy, lead - cx)
    theta = start + math.copysign(1.0, radius) * sign * a / rho
    return cx + (rho + b) * math.cos(theta), cy + (rho + b) * math.sin(theta)


def sensor(row: dict, age_key: str, valid_key: str) -> policy.SensorInput | None:
    if row[age_key] == "":
        return None
    if row["cls"] == "zero":  # a scan without a single point: a blinded sensor's
        pts, labels, conf = np.zeros((0, 3), np.float32), np.zeros(0, np.uint8), np.zeros(0, np.float16)
    elif row["cls"] == "none":  # nothing in the fields: one return of the ground far outside them
        pts = np.array([[30.0, 30.0, 0.0]], np.float32)
        labels = np.array([class_id("driveable_ground")], np.uint8)
        conf = np.array([0.9], np.float16)
    else:
        x, y = place(row)
        pts = np.array([[x, y, float(row["z_m"])]], np.float32)
        labels = np.array([class_id(row["cls"])], np.uint8)
        conf = np.array([float(row["conf"])], np.float16)
    stamp = NOW - int(float(row[age_key]) * MS)
    return policy.SensorInput(pts, labels, conf, stamp, row[valid_key] == "1")


def inputs(row: dict) -> policy.Inputs:
    sensors = {
        name: s
        for name, s in (
            ("front", sensor(row, "front_age_ms", "front_valid")),
            ("rear_down", sensor(row, "rear_age_ms", "rear_valid")),
        )
        if s is not None
    }
    vehicle = None
    if row["vehicle_age_ms"] != "":
        stamp = NOW - int(float(row["vehicle_age_ms"]) * MS)
        direction = Direction[row["direction"]]
        vehicle = policy.VehicleInput(
            float(row["speed_mps"]), float(row["steer_rad"]), direction, stamp, True
        )
    return policy.Inputs(sensors=sensors, vehicle=vehicle)


def previous(row: dict) -> policy.PolicyState:
    since = None if row["prev_clear_ago_ms"] == "" else NOW - int(float(row["prev_clear_ago_ms"]) * MS)
    state = SafetyState[row["prev_state"]]
    return policy.PolicyState(
        state, policy.NONE if state is SafetyState.DRIVE else Reason.OBSTACLE_STOP, since
    )


def test_table_is_large_and_covers_every_state():
    assert len(ROWS) > 250
    assert {r["expected_state"] for r in ROWS} == {"DRIVE", "SLOW", "STOP", "FAULT"}


@pytest.mark.parametrize("row", ROWS, ids=[r["case"] for r in ROWS])
def test_expected_outcome(row):
    decision, new_state = policy.decide(inputs(row), previous(row), TABLE_LIMITS, NOW)
    assert decision.state.name == row["expected_state"], decision
    assert new_state.state == decision.state
    for bit in filter(None, row["expected_bits"].split("|")):
        assert decision.reason & Reason[bit], (bit, decision.reason)
    if row["expected_state"] == "DRIVE":
        assert decision.reason == policy.NONE
        assert decision.speed_cap_mps == TABLE_LIMITS.speed.max_speed_mps
    if row["expected_state"] in ("STOP", "FAULT"):
        assert decision.speed_cap_mps == 0.0
