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


def test_a_guard_mount_can_take_the_trucks_self_mask_file(tmp_path):
    from forksense.lidar.self_mask import load_self_mask
    from services.safety.config import GuardMount

    mask = load_self_mask()
    mount = GuardMount(
        origin_xy_m=(1.3, 0.0), self_mask=[(5, 6, 5, 6, 0, 1)], self_mask_file="deploy/config/self_mask.yaml"
    )
    assert len(mount.self_mask) == 1 + len(mask.parts)  # the boxes given, then the file's, grown
    x0, x1, *_ = mount.self_mask[1]
    first = next(iter(mask.parts.values())).box
    assert (x0, x1) == pytest.approx((first[0] - mask.margin_m, first[1] + mask.margin_m))
    bad = tmp_path / "mask.yaml"
    bad.write_text("margin_m: 0.05\nparts: {}\n")
    with pytest.raises(ValidationError, match="mask.yaml"):
        GuardMount(origin_xy_m=(0.0, 0.0), self_mask_file=str(bad))


@pytest.mark.parametrize("profile", ["deploy/config/safety_cpu.yaml", "deploy/config/safety_gpu.yaml"])
def test_each_guard_masks_all_of_the_trucks_body(profile):
    """The profiles' coarse mask boxes (grown for mixed pixels at the body's edges) hold every part of
    deploy/config/self_mask.yaml, the truck the simulator renders: none of it can count as an obstacle."""
    import yaml

    from forksense.lidar.self_mask import load_self_mask

    mask = load_self_mask()
    policy_cfg = yaml.safe_load(open(profile))["policy"]
    for name, cover in policy_cfg["sensors"].items():
        boxes = np.array(cover["guard"]["self_mask"], float)
        for part, body in mask.parts.items():
            b = np.array(body.box) + np.array([-1, 1, -1, 1, -1, 1]) * mask.margin_m
            axes = [np.linspace(b[2 * k], b[2 * k + 1], 6) for k in range(3)]  # a grid through the grown part
            pts = np.stack(np.meshgrid(*axes), axis=-1).reshape(-1, 3)
            lo, hi = boxes[:, 0::2], boxes[:, 1::2]
            held = ((pts[:, None, :] >= lo) & (pts[:, None, :] <= hi)).all(axis=2).any(axis=1)
            assert held.all(), f"{profile}: {name}: {part} {body.box}: {pts[~held][:3].tolist()} unmasked"
