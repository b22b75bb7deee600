"""Segmentation labels the class table cannot index (wrong dtype, out of 0..255, negative) make that
sensor INVALID_INPUT, which recovers with the next good message, instead of an exception in the LUT lookup
that latched FAULT (INTERNAL_ERROR) until a restart; valid integer labels of any width still count."""

import numpy as np
import pytest

from forksense.can.dbc import Direction, Reason, SafetyState
from services.safety import policy
from services.safety.config import SafetyLimits

NOW_NS = 10**18
LIMITS = SafetyLimits()
POINTS = np.tile(np.array([[3.5, 0.0, 0.5]], np.float32), (5, 1))  # in the stop field at standstill
FAR = np.array([[30.0, 30.0, 0.0]], np.float32)  # far outside every field


def _decide(labels: np.ndarray, state: policy.PolicyState = policy.INITIAL_STATE, t: int = NOW_NS):
    pts = POINTS[: labels.size] if labels.size else FAR[: labels.size]
    scan = policy.SensorInput(pts, labels, np.ones(labels.size, np.float32), t, True)
    vehicle = policy.VehicleInput(0.0, 0.0, Direction.STANDSTILL, t, True)
    return policy.decide(policy.Inputs({"front": scan, "rear_down": scan}, vehicle), state, LIMITS, t)


@pytest.mark.parametrize(
    "labels",
    [
        np.full(5, 300, np.uint16),
        np.full(5, -1, np.int64),
        np.full(5, 2.0, np.float32),
        np.ones(5, bool),
    ],
    ids=["uint16-300", "int64-negative", "float32", "bool"],
)
def test_unindexable_labels_are_invalid_input_not_a_latched_fault(labels):
    decision, state = _decide(labels)
    assert decision.state is SafetyState.STOP and decision.reason & Reason.INVALID_INPUT
    assert state.state is not SafetyState.FAULT
    t = NOW_NS
    for _ in range(40):  # 0.8 s of clear, good input releases (hold 500 ms): nothing latched
        t += 20_000_000
        decision, state = _decide_far(np.zeros(1, np.uint8), state, t)
    assert decision.state is SafetyState.DRIVE


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.int32, np.int64, np.uint64])
def test_integer_labels_of_any_width_count(dtype):
    decision, _ = _decide(np.full(5, 2, dtype))  # forklift
    assert decision.state is SafetyState.STOP and decision.reason & Reason.OBSTACLE_STOP
    assert decision.nearest_obstacle_class == 2


def _decide_far(labels: np.ndarray, state: policy.PolicyState, t: int):
    scan = policy.SensorInput(FAR, labels, np.ones(1, np.float32), t, True)
    vehicle = policy.VehicleInput(0.0, 0.0, Direction.STANDSTILL, t, True)
    return policy.decide(policy.Inputs({"front": scan, "rear_down": scan}, vehicle), state, LIMITS, t)


@pytest.mark.parametrize("dtype", [np.uint8, np.int64, np.uint64])
def test_one_far_point_with_wide_labels_is_well_formed(dtype):
    decision, _ = _decide_far(np.zeros(1, dtype), policy.INITIAL_STATE, NOW_NS)
    assert not decision.reason & Reason.INVALID_INPUT


@pytest.mark.parametrize("dtype", [np.uint8, np.int64])
def test_zero_points_is_invalid_whatever_the_labels_dtype(dtype):
    """Finding: both sensors' valid, fresh, empty segmentations gave DRIVE (a blinded sensor's)."""
    decision, _ = _decide(np.zeros(0, dtype))
    assert decision.state is SafetyState.STOP
    assert decision.reason & Reason.INVALID_INPUT and decision.reason & Reason.SENSOR_UNCOVERED
