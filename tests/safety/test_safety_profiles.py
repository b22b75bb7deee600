"""The shipped safety profiles: their reaction time covers every input age the watchdog accepts.

T and the staleness bound both follow from the perception the unit achieves. An input up to the stale
bound old (capture to decision) clears a sector, so scan age + inference in the budget must be at least
that bound, or the fields are shorter than the data's real age needs (SafetyLimits validates it).
"""

from pathlib import Path

import pytest

from forksense.config import ConfigError, load
from forksense.lidar.mounts import load_mounts
from services.safety import fields
from services.safety.config import SafetyLimits
from services.safety.service import SafetySettings, load_limits

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "config"


@pytest.mark.parametrize("name", ["safety_gpu.yaml", "safety_cpu.yaml"])
def test_reaction_budget_covers_the_accepted_input_age(name):
    limits = load_limits(load(SafetySettings, DEPLOY / name))
    assert limits is not None
    r = limits.reaction
    assert r.scan_age_ms + r.inference_ms == limits.watchdog.stale_bound_ms


def test_gpu_profile_fields_at_working_speed():
    """Figures worked by hand for the profile's comment: T = 0.53 s, a = 1.0, x1.1 + 0.35 m."""
    limits = load_limits(load(SafetySettings, DEPLOY / "safety_gpu.yaml"))
    assert limits.reaction.reaction_time_s == pytest.approx(0.53)
    fs = fields.field_set(2.0, limits)
    assert fs.obstacle_stop.length_m == pytest.approx(1.1 * (2.0 * 0.53 + 2.0) + 0.35)  # 3.72 m
    assert fs.obstacle_slow.length_m == pytest.approx(3.716 + 3.0)


@pytest.mark.parametrize("name", ["safety_gpu.yaml", "safety_cpu.yaml"])
def test_every_sensor_has_a_guard_at_its_mount(name):
    limits = load(SafetySettings, DEPLOY / name).policy
    mounts = load_mounts(DEPLOY / "mounts.yaml")
    for sensor, cover in limits.sensors.items():
        assert cover.guard is not None, sensor
        assert cover.guard.origin_xy_m == pytest.approx(tuple(mounts[sensor].xyz_m[:2]))


def test_cpu_profile_drives_at_one_metre_per_second_on_geometry():
    limits = load(SafetySettings, DEPLOY / "safety_cpu.yaml").policy
    # Frames from the demo's 2.5 Hz simulated sensors are accepted up to 800 ms old
    assert limits.speed.max_speed_mps == 1.0 and limits.watchdog.stale_bound_ms == 800
    assert limits.reaction.reaction_time_s == pytest.approx(1.08)
    assert fields.field_set(1.0, limits).obstacle_stop.length_m == pytest.approx(1.1 * (1.08 + 0.5) + 0.35)
    # the labels are always older than this on the CPU: every geometric obstacle is a possible person
    assert limits.watchdog.semantic_stale_ms <= 300


def test_defaults_are_consistent_and_a_short_budget_is_refused():
    d = SafetyLimits()
    assert d.reaction.scan_age_ms + d.reaction.inference_ms >= d.watchdog.stale_bound_ms
    with pytest.raises(ValueError, match="reaction.scan_age_ms \\+ reaction.inference_ms = 200 ms is below"):
        SafetyLimits(reaction={"scan_age_ms": 100, "inference_ms": 100})
    with pytest.raises(ConfigError, match="policy.release.hold_ms"):
        load(SafetySettings, DEPLOY / "safety_gpu.yaml", {"policy.release.hold_ms": 0})
