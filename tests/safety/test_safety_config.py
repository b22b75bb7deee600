"""SafetyLimits rejects every non-finite figure: YAML's .nan / .inf would otherwise pass the bounds (or
meet none) and turn a field test or a watchdog off, e.g. a NaN ground height that no point is above."""

import math

import numpy as np
import pytest
from pydantic import ValidationError

from forksense.can.dbc import Direction, SafetyState
from services.safety import policy
from services.safety.config import SafetyLimits

NOW_NS = 10**18


@pytest.mark.parametrize(
    "section, key",
    [
        ("detection", "ground_z_m"),  # no bound at all
        ("detection", "max_height_m"),
        ("watchdog", "stale_floor_ms"),
        ("watchdog", "stale_periods"),
        ("watchdog", "vehicle_timeout_ms"),
        ("watchdog", "max_future_ms"),
        ("fields", "length_margin_m"),
        ("truck", "width_m"),
    ],
)
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_figures_are_config_errors(section, key, value):
    with pytest.raises(ValidationError):
        SafetyLimits.model_validate({section: {key: value}})


def test_non_finite_speed_band_is_a_config_error():
    with pytest.raises(ValidationError):
        SafetyLimits.model_validate({"fields": {"speed_bands_mps": [0.5, math.nan, 2.0]}})


def test_an_obstacle_in_the_stop_field_stops_with_the_default_limits():
    # a NaN ground height must not turn this into DRIVE
    pts = np.tile(np.array([[3.5, 0.0, 0.5]], np.float32), (5, 1))
    scan = policy.SensorInput(pts, np.full(5, 2, np.uint8), np.ones(5, np.float32), NOW_NS, True)
    vehicle = policy.VehicleInput(0.0, 0.0, Direction.STANDSTILL, NOW_NS, True)
    inputs = policy.Inputs({"front": scan, "rear_down": scan}, vehicle)
    driving = policy.PolicyState(SafetyState.DRIVE, policy.NONE)
    decision, _ = policy.decide(inputs, driving, SafetyLimits(), NOW_NS)
    assert decision.state is SafetyState.STOP


def test_infinite_decision_stale_bound_is_a_config_error():
    from services.safety.service import SafetySettings

    with pytest.raises(ValidationError):
        SafetySettings(decision_stale_ms=math.inf)
