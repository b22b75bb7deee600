"""Protective fields like a safety laser scanner's, swept along the path the steering angle predicts.

Pure numpy, no I/O. Lengths (docs/design.md, safety stage), for the upper speed v of the band the
measured speed falls in, with T the reaction time and a the deceleration:

    stop   = tolerance x (v T + v^2 / (2 a)) + length_margin
    slow   = stop + slowdown_time x v
    person = obstacle field + person_length_margin along the path, + person_lateral_margin each side
    half width = truck width / 2 + lateral_margin

Geometry and sign convention. Vehicle frame ISO 8855 (x forward, y left, origin at the rear axle centre).
The truck steers with its rear wheels, so the front axle is fixed and the instantaneous centre of rotation
lies on the front axle line x = wheelbase. `steering_angle_rad` > 0 means the truck turns LEFT when it
drives forward (the rear wheels point to the right); the front axle centre then moves on a circle of
curvature kappa = tan(angle) / wheelbase about C = (wheelbase, 1 / kappa). A field is the band of
+- half width around the circle that the centre of the leading face (front face driving forward, back
face in reverse) follows about C, from that face up to the field length measured along the arc (at most
half a turn). For |kappa| below STRAIGHT_CURVATURE the field is a rectangle. Known limit: the swing-out
of the truck's trailing end in a turn is not in the field (the certified scanners cover the body).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.safety.config import SafetyLimits

STRAIGHT_CURVATURE_1PM = 1e-4  # radius 10 km: treated as straight
FACE_TOLERANCE_M = 1e-3  # a point on the leading face (float32 rounding either side) is in the field


@dataclass(frozen=True)
class FieldSpec:
    length_m: float  # along the path, from the leading face
    half_width_m: float

    def grown(self, by_m: float) -> FieldSpec:
        return FieldSpec(self.length_m + by_m, self.half_width_m + by_m)


@dataclass(frozen=True)
class FieldSet:
    band_speed_mps: float
    obstacle_stop: FieldSpec
    obstacle_slow: FieldSpec
    person_stop: FieldSpec
    person_slow: FieldSpec


def stopping_distance_m(speed_mps: float, reaction_s: float, decel_mps2: float) -> float:
    return speed_mps * reaction_s + speed_mps**2 / (2.0 * decel_mps2)


def field_set(band_speed_mps: float, limits: SafetyLimits) -> FieldSet:
    f = limits.fields
    stop = f.tolerance_factor * stopping_distance_m(
        band_speed_mps, limits.reaction.reaction_time_s, f.deceleration_mps2
    )
    stop += f.length_margin_m
    slow = stop + f.slowdown_time_s * band_speed_mps
    half = limits.truck.width_m / 2.0 + f.lateral_margin_m
    person_half = half + f.person_lateral_margin_m
    extra = f.person_length_margin_m
    return FieldSet(
        band_speed_mps=band_speed_mps,
        obstacle_stop=FieldSpec(stop, half),
        obstacle_slow=FieldSpec(slow, half),
        person_stop=FieldSpec(stop + extra, person_half),
        person_slow=FieldSpec(slow + extra, person_half),
    )


def band_index(speed_mps: float, limits: SafetyLimits) -> int | None:
    """Index of the first band whose upper speed covers |speed|; None above the last band."""
    for i, upper in enumerate(limits.fields.speed_bands_mps):
        if abs(speed_mps) <= upper:
            return i
    return None


def path_curvature_1pm(steering_angle_rad: float, wheelbase_m: float) -> float:
    """Curvature of the front axle centre's path; > 0 turns left (see the module docstring)."""
    return math.tan(steering_angle_rad) / wheelbase_m


@dataclass(frozen=True)
class Path:
    """The path of the leading face's centre for one direction of travel."""

    lead_x_m: float  # the leading face's centre is (lead_x_m, 0)
    curvature_1pm: float
    sign: int  # +1 forward, -1 reverse
    wheelbase_m: float

    @property
    def straight(self) -> bool:
        return abs(self.curvature_1pm) < STRAIGHT_CURVATURE_1PM

    @property
    def centre(self) -> tuple[float, float]:
        return (self.wheelbase_m, 1.0 / self.curvature_1pm)

    @property
    def radius_m(self) -> float:
        cx, cy = self.centre
        return math.hypot(self.lead_x_m - cx, cy)


def make_path(limits: SafetyLimits, steering_angle_rad: float, sign: int) -> Path:
    t = limits.truck
    lead = t.wheelbase_m + t.front_overhang_m if sign > 0 else -t.rear_overhang_m
    return Path(lead, path_curvature_1pm(steering_angle_rad, t.wheelbase_m), sign, t.wheelbase_m)


def path_coordinates(path: Path, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s, d): arc length ahead of the leading face along its path, and unsigned lateral offset."""
    if path.straight:
        return path.sign * (x - path.lead_x_m), np.abs(y)
    cx, cy = path.centre
    lx, ly = path.lead_x_m - cx, -cy
    px, py = x - cx, y - cy
    angle = np.arctan2(lx * py - ly * px, lx * px + ly * py)  # from the leading point, counter-clockwise
    turn = math.copysign(1.0, path.curvature_1pm) * path.sign  # +1: the leading point turns counter-cw
    rho = path.radius_m
    return rho * angle * turn, np.abs(np.hypot(px, py) - rho)


def centre_line(path: Path, length_m: float, samples: int = 17) -> np.ndarray:
    """Points on the leading face's path from 0 to length_m (capped at half a turn), samples x 2."""
    s = np.linspace(0.0, length_m, samples)
    if path.straight:
        return np.stack([path.lead_x_m + path.sign * s, np.zeros_like(s)], axis=1)
    cx, cy = path.centre
    rho = path.radius_m
    turn = math.copysign(1.0, path.curvature_1pm) * path.sign
    start = math.atan2(-cy, path.lead_x_m - cx)
    theta = start + turn * np.minimum(s / rho, math.pi)
    return np.stack([cx + rho * np.cos(theta), cy + rho * np.sin(theta)], axis=1)


def bounding_box(path: Path, spec: FieldSpec, samples: int = 17) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) containing the field: exact when straight, else the sampled centre line
    grown by the half width and the sample spacing (which covers the arc between samples)."""
    if path.straight:
        ends = (path.lead_x_m - path.sign * FACE_TOLERANCE_M, path.lead_x_m + path.sign * spec.length_m)
        return min(ends), max(ends), -spec.half_width_m, spec.half_width_m
    line = centre_line(path, spec.length_m, samples)
    pad = spec.half_width_m + spec.length_m / (samples - 1)  # spacing covers the arc between samples
    lo = line.min(axis=0) - pad
    hi = line.max(axis=0) + pad
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def inside(s: np.ndarray, d: np.ndarray, spec: FieldSpec) -> np.ndarray:
    """Point-in-field test on path coordinates."""
    return (s >= -FACE_TOLERANCE_M) & (s <= spec.length_m) & (d <= spec.half_width_m)
