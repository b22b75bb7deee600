"""The shipped safety profiles: their reaction time covers every input age the watchdog accepts.

docs/design.md, safety stage: T and the staleness bound both follow from the perception the unit achieves. A
segmentation up to the stale bound old (capture to decision) is acted on, so scan age + inference in
the budget must be at least that bound, or the fields are shorter than the data's real age needs.
"""

from pathlib import Path

import pytest

from forksense.config import load
from services.safety import fields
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
