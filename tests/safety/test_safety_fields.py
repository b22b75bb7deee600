"""Field geometry (services/safety/fields.py): lengths, bands, the swept arc, bounding boxes."""

import math

import numpy as np
import pytest

from services.safety import fields as F
from services.safety.config import SafetyLimits

LIMITS = SafetyLimits()


@pytest.mark.parametrize(
    ("speed", "expected_m"), [(0.5, 0.779), (1.0, 1.483), (1.5, 2.462), (2.0, 3.716), (3.0, 7.049)]
)
def test_stop_field_lengths_match_reference_section_7(speed, expected_m):
    """Defaults: T = 150 + 100 + 20 + 10 + 50 + 200 ms = 0.53 s; stop = 1.1 (v T + v^2 / 2) + 0.35."""
    fs = F.field_set(speed, LIMITS)
    assert fs.obstacle_stop.length_m == pytest.approx(expected_m, abs=0.005)
    assert fs.obstacle_slow.length_m == pytest.approx(expected_m + 1.5 * speed, abs=0.005)
    assert fs.person_stop.half_width_m == pytest.approx(fs.obstacle_stop.half_width_m + 0.8)


def test_bands():
    assert [F.band_index(v, LIMITS) for v in (0.0, 0.5, 0.51, 1.0, 2.0, -1.2)] == [0, 0, 1, 1, 3, 2]
    assert F.band_index(2.01, LIMITS) is None


def test_curvature_sign_convention():
    assert F.path_curvature_1pm(0.3, 1.6) > 0  # turns left
    assert F.path_curvature_1pm(-0.3, 1.6) < 0
    assert F.path_curvature_1pm(0.0, 1.6) == 0.0


def test_left_turn_arc_points_are_on_path_right_turn_mirrors():
    left = F.make_path(LIMITS, 0.4, +1)
    line = F.centre_line(left, 2.0, samples=5)
    assert line[-1, 1] > 0.1  # bends to the left
    s, d = F.path_coordinates(left, line[:, 0], line[:, 1])
    assert np.allclose(s, np.linspace(0, 2.0, 5)) and np.allclose(d, 0.0, atol=1e-9)
    right = F.make_path(LIMITS, -0.4, +1)
    mirrored = F.centre_line(right, 2.0, samples=5)
    assert np.allclose(mirrored[:, 1], -line[:, 1])


def test_reverse_path_starts_at_back_face_and_moves_backwards():
    path = F.make_path(LIMITS, 0.2, -1)
    assert path.lead_x_m == -LIMITS.truck.rear_overhang_m
    line = F.centre_line(path, 1.0, samples=3)
    assert line[-1, 0] < path.lead_x_m
    # steer > 0: the rear wheels point to the right; rolling backwards they carry the back face to the left
    assert line[-1, 1] > 0
    s, _ = F.path_coordinates(path, line[:, 0], line[:, 1])
    assert np.allclose(s, [0.0, 0.5, 1.0])


def test_straight_coordinates_and_inside():
    path = F.make_path(LIMITS, 0.0, +1)
    assert path.straight
    s, d = F.path_coordinates(path, np.array([2.8, 3.8, 1.0]), np.array([0.0, -0.5, 0.0]))
    assert np.allclose(s, [0.0, 1.0, -1.8]) and np.allclose(d, [0.0, 0.5, 0.0])
    spec = F.FieldSpec(1.0, 0.5)
    assert F.inside(s, d, spec).tolist() == [True, True, False]
    assert spec.grown(0.1) == F.FieldSpec(1.1, 0.6)


@pytest.mark.parametrize("steer", [-1.2, -0.5, -0.05, 0.0, 0.05, 0.5, 1.2])
@pytest.mark.parametrize("sign", [1, -1])
def test_bounding_box_contains_the_field(steer, sign):
    path = F.make_path(LIMITS, steer, sign)
    spec = F.FieldSpec(6.0, 1.6)
    x0, x1, y0, y1 = F.bounding_box(path, spec)
    rng = np.random.default_rng(1)
    x = rng.uniform(-15, 15, 200_000)
    y = rng.uniform(-15, 15, 200_000)
    s, d = F.path_coordinates(path, x, y)
    inside = F.inside(s, d, spec)
    assert inside.any()
    assert (x[inside] >= x0).all() and (x[inside] <= x1).all()
    assert (y[inside] >= y0).all() and (y[inside] <= y1).all()


def test_tight_turn_field_stops_at_half_a_turn():
    path = F.make_path(LIMITS, 1.2, +1)
    line = F.centre_line(path, 100.0, samples=9)
    # capped at pi: the last point is diametrically opposite the start about the centre
    cx, cy = path.centre
    assert math.hypot(line[-1, 0] - cx, line[-1, 1] - cy) == pytest.approx(path.radius_m)
    start = np.array([path.lead_x_m - cx, -cy])
    end = line[-1] - np.array([cx, cy])
    assert np.dot(start, end) == pytest.approx(-(path.radius_m**2))


def test_straight_centre_line_and_exact_box():
    path = F.make_path(LIMITS, 0.0, -1)
    line = F.centre_line(path, 2.0, samples=3)
    assert np.allclose(line, [[-0.6, 0.0], [-1.6, 0.0], [-2.6, 0.0]])
    x0, x1, y0, y1 = F.bounding_box(path, F.FieldSpec(2.0, 0.8))
    assert (x0, y0, y1) == pytest.approx((-2.6, -0.8, 0.8)) and x1 == pytest.approx(-0.6 + F.FACE_TOLERANCE_M)
