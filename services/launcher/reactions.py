"""The simulated truck's run and the safety stage's reaction to scripted intrusions (summary.json).

An intrusion is a scripted person of the scenario (deploy/scenarios/*.yaml) stepping into the truck's
person stop field: the field the safety stage must stop for when a person is in it, sized for the speed
band of the truck's speed at that moment and laid along the path of its steering angle
(services/safety/fields.py). Every obstacle the geometric guard sees is a possible person while the
semantics are stale, so this is what the stage promises from geometry alone. The person is a disc of
PERSON_RADIUS_M; its position comes from the scenario and the simulator's clock (the ingest's epoch),
the truck's from the simulated vehicle's pose stream (fk/{vehicle}/sim/vehicle/pose).

capture_to_stop_ms: from the capture of the first scan at or after the intrusion (the simulated
sensors capture on multiples of their period: `phase_lock`) to the first STOP command published after
that capture. A STOP already in force at that capture gives 0 and `stopped_before: true`; no STOP within
WINDOW_S gives null. Pure: plain numbers in, dicts out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

import services.safety.fields as F
from forksense.contracts.messages import SafetyState
from forksense.scenario import Scenario, track
from services.safety.config import SafetyLimits

PERSON_RADIUS_M = 0.25  # shoulders of an adult, seen from above
WINDOW_S = 10.0  # a STOP later than this after an intrusion is no reaction to it
STOP = int(SafetyState.SAFETY_STATE_STOP)


@dataclass(frozen=True)
class PoseSample:
    t_ns: int  # wall clock, as the simulated vehicle stamped it
    x_m: float  # vehicle frame origin (rear axle centre) in the yard
    y_m: float
    yaw_rad: float
    speed_mps: float
    steering_rad: float


@dataclass(frozen=True)
class CommandSample:
    t_ns: int  # SafetyCommand header.publish_ns
    state: int
    reason: str  # the reason bits' names, "|"-joined


@dataclass(frozen=True)
class Intrusion:
    t_ns: int
    person: int  # index among the scenario's scripted persons


def vehicle_summary(poses: list[PoseSample]) -> dict[str, float]:
    """Top speed and distance driven (sum of the pose steps) of the simulated truck."""
    if not poses:
        return {"max_speed_mps": 0.0, "distance_m": 0.0}
    xy = np.array([(p.x_m, p.y_m) for p in poses])
    steps = np.linalg.norm(np.diff(xy, axis=0), axis=1) if len(xy) > 1 else np.zeros(0)
    return {
        "max_speed_mps": round(max(p.speed_mps for p in poses), 3),
        "distance_m": round(float(steps.sum()), 2),
    }


def _in_field(persons_xy: np.ndarray, pose: PoseSample, limits: SafetyLimits, fields: dict) -> np.ndarray:
    """Which person discs at persons_xy (P, 2, yard) are inside the person stop field of the truck at
    `pose`; `fields` caches the field of each speed band over the calls."""
    dx, dy = persons_xy[:, 0] - pose.x_m, persons_xy[:, 1] - pose.y_m
    c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    band = F.band_index(pose.speed_mps, limits)
    bands = limits.fields.speed_bands_mps
    band = len(bands) - 1 if band is None else band
    if band not in fields:
        fields[band] = F.field_set(bands[band], limits).person_stop.grown(PERSON_RADIUS_M)
    path = F.make_path(limits, pose.steering_rad, +1 if pose.speed_mps >= 0 else -1)
    sd = F.path_coordinates(path, c * dx + s * dy, -s * dx + c * dy)
    inside: np.ndarray = F.inside(*sd, fields[band])
    return inside


def intrusions(
    scenario: Scenario, epoch_ns: int, poses: list[PoseSample], limits: SafetyLimits
) -> list[Intrusion]:
    """Each time a scripted person goes from outside the person stop field to inside it."""
    if scenario.route is None:
        return []
    persons = [track(a, scenario.route) for a in scenario.actors if a.kind == "person"]
    if not persons:
        return []
    inside = np.zeros(len(persons), bool)
    fields: dict = {}
    out = []
    for pose in poses:
        t_s = (pose.t_ns - epoch_ns) / 1e9
        xy = np.array([person.at(t_s)[:2] for person in persons])
        now = _in_field(xy, pose, limits, fields)
        out += [Intrusion(pose.t_ns, int(i)) for i in np.flatnonzero(now & ~inside)]
        inside = now
    return out


def first_capture_ns(t_ns: int, period_ns: int, phase_lock: bool) -> int:
    """The capture instant of the first scan at or after t_ns (phase-locked sensors capture on whole
    multiples of their period; otherwise t_ns itself, which makes the reaction an upper bound)."""
    return -(-t_ns // period_ns) * period_ns if phase_lock else t_ns


def reaction(
    intrusion: Intrusion, commands: list[CommandSample], capture_ns: int, t0_ns: int
) -> dict[str, object]:
    """One summary.json reaction entry: when, what stopped, how long after the capture."""
    before = [c for c in commands if c.t_ns < capture_ns]
    after = [c for c in commands if capture_ns <= c.t_ns <= capture_ns + WINDOW_S * 1e9]
    entry: dict[str, object] = {"t_s": round((intrusion.t_ns - t0_ns) / 1e9, 3), "person": intrusion.person}
    if before and before[-1].state == STOP:
        return {**entry, "cause": before[-1].reason, "capture_to_stop_ms": 0.0, "stopped_before": True}
    stop = next((c for c in after if c.state == STOP), None)
    if stop is None:
        return {**entry, "cause": "none", "capture_to_stop_ms": None, "stopped_before": False}
    ms = round((stop.t_ns - capture_ns) / 1e6, 1)
    return {**entry, "cause": stop.reason, "capture_to_stop_ms": ms, "stopped_before": False}


def reactions(
    scenario: Scenario,
    epoch_ns: int,
    poses: list[PoseSample],
    commands: list[CommandSample],
    limits: SafetyLimits,
    period_ns: int,
    phase_lock: bool,
    t0_ns: int,
) -> list[dict[str, object]]:
    """summary.json's `reactions`: one entry per intrusion seen while commands were flowing."""
    if not commands:
        return []
    out = []
    for hit in intrusions(scenario, epoch_ns, poses, limits):
        if hit.t_ns < commands[0].t_ns:
            continue  # before the safety stage spoke: nothing to react with
        capture = first_capture_ns(hit.t_ns, period_ns, phase_lock)
        out.append(reaction(hit, commands, capture, t0_ns))
    return out


def reaction_stats(entries: list[dict[str, object]]) -> dict[str, object]:
    """Percentiles of capture_to_stop_ms over the intrusions that needed a new STOP, and the counts."""
    fresh = [e["capture_to_stop_ms"] for e in entries if not e["stopped_before"]]
    fresh = [float(ms) for ms in fresh if isinstance(ms, float)]
    return {
        "intrusions": len(entries),
        "stopped_before": sum(1 for e in entries if e["stopped_before"]),
        "no_stop": sum(1 for e in entries if e["capture_to_stop_ms"] is None),
        "capture_to_stop_ms": _pct(fresh),
    }


def _pct(values: list[float]) -> dict[str, float | int | None]:
    if not values:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    a = np.asarray(values)
    return {
        "p50": round(float(np.percentile(a, 50)), 1),
        "p99": round(float(np.percentile(a, 99)), 1),
        "max": round(float(a.max()), 1),
        "n": len(values),
    }
