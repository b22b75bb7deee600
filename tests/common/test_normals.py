"""Surface normals on analytic scenes: planes, spheres, cylinders, depth jumps, the wrap, missing returns."""

from __future__ import annotations

import numpy as np
import pytest
from preprocess_synth import angle_deg, cast, cylinder, geometry, mount, plane, sphere

from forksense.lidar.geometry import PreprocessError
from forksense.lidar.normals import normals_planar, surface_normals

ROOF = mount(x=0.8, z=2.3)  # front sensor: roof, forward, 2.3 m up


def _normals(geo, r, method="forward", **kw):
    r32 = r.astype(np.float32)
    valid = r32 > 0
    p = geo.points(r32, valid)
    n, ok = normals_planar(p, valid, geo.sensor_range(r32, valid), method, rays=geo.direction, **kw)
    return p, valid, n, ok


PLANES = [  # (name, normal, offset, mount): every plane seen from the outside
    ("ground", (0, 0, 1), 0.0, ROOF),
    ("wall_ahead", (-1, 0, 0), -6.0, ROOF),
    ("wall_left", (0, -1, 0), -4.0, ROOF),
    ("ramp_30deg", (-np.sin(np.pi / 6), 0, np.cos(np.pi / 6)), 0.0, ROOF),
    ("slanted_wall", (-1, -1, 0.2), -7.0, ROOF),
    ("ground_pitched_sensor", (0, 0, 1), 0.0, mount(x=-0.3, z=2.2, yaw_deg=180, pitch_deg=30)),
]


@pytest.mark.parametrize("method", ["forward", "scharr"])
@pytest.mark.parametrize("name,normal,offset,T", PLANES, ids=[p[0] for p in PLANES])
def test_plane_normals_are_exact_and_face_the_sensor(name, normal, offset, T, method):
    geo = geometry(T, h=64, w=256)
    r, truth = cast(geo, lambda o, d: plane(o, d, normal, offset), max_range_m=30)
    _, valid, n, ok = _normals(geo, r, method)
    near = valid & (r < 15)
    coverage = {"forward": 0.9, "scharr": 0.75}[method]  # scharr needs the whole 3x3 patch
    assert ok[near].mean() > coverage, f"{name}: only {ok[near].mean():.0%} of near pixels got a normal"
    err = angle_deg(n[:, ok], truth[:, ok])
    assert np.percentile(err, 99) < 0.1, f"{name}: p99 angle error {np.percentile(err, 99):.2f} deg"
    assert not (ok & ~valid).any()


def test_ground_normals_point_up_in_the_vehicle_frame():
    geo = geometry(ROOF)
    r, _ = cast(geo, lambda o, d: plane(o, d, (0, 0, 1), 0.0), max_range_m=30)
    _, _, n, ok = _normals(geo, r)
    assert ok.sum() > 1000
    assert (n[2, ok] > 0.999).all()


@pytest.mark.parametrize("method", ["forward", "scharr"])
@pytest.mark.parametrize("radius_m,distance_m", [(1.0, 4.0), (0.5, 3.0)])
def test_sphere_normals_within_bounds(method, radius_m, distance_m):
    """A difference normal is the normal half a step away: error ~ step / (2 R) on a sphere."""
    geo = geometry(ROOF, h=128, w=2048)  # OS0-128-like spacing: 0.7 deg vertical
    center = (0.8 + distance_m, 0.5, 2.3)
    r, truth = cast(geo, lambda o, d: sphere(o, d, center, radius_m))
    _, valid, n, ok = _normals(geo, r, method)
    assert valid.sum() > 50 and ok.sum() > 0.5 * valid.sum()
    err = angle_deg(n[:, ok], truth[:, ok])
    step_deg = np.degrees(distance_m * np.deg2rad(90 / 127) / (2 * radius_m))
    assert np.median(err) < 1.5 * step_deg, (np.median(err), step_deg)
    assert (
        np.percentile(err, 95) < 5 * step_deg
    )  # the silhouette rim is grazing, (np.percentile(err, 95), step_deg)


@pytest.mark.parametrize("method", ["forward", "scharr"])
def test_cylinder_normals_are_horizontal_and_radial(method):
    geo = geometry(ROOF, h=64, w=1024)
    r, truth = cast(geo, lambda o, d: cylinder(o, d, (4.0, -1.0), 0.3), max_range_m=20)
    _, valid, n, ok = _normals(geo, r, method)
    assert ok.sum() > 0.5 * valid.sum() > 20
    err = angle_deg(n[:, ok], truth[:, ok])
    assert np.median(err) < 3.0 and np.percentile(err, 95) < 10.0
    assert np.abs(n[2, ok]).max() < 0.05  # the vertical direction is exact


@pytest.mark.parametrize("method", ["forward", "scharr"])
def test_no_normal_across_a_depth_discontinuity(method):
    """A pole 2 m away in front of a wall 8 m away: every normal belongs to its own surface."""
    geo = geometry(ROOF, h=32, w=512)
    pole = lambda o, d: cylinder(o, d, (2.8, 0.0), 0.15)  # noqa: E731
    wall = lambda o, d: plane(o, d, (-1, 0, 0), -8.8)  # noqa: E731
    r, truth = cast(geo, pole, wall, max_range_m=20)
    _, valid, n, ok = _normals(geo, r, method)
    err = angle_deg(n[:, ok], truth[:, ok])
    assert err.max() < 20.0, f"a normal mixes the pole and the wall: {err.max():.1f} deg"
    on_pole = valid & (r < 3)
    assert ok[on_pole].sum() > 0, "the pole got no normals at all"


def test_backward_fallback_keeps_normals_on_the_far_edge_of_a_surface():
    """The pixel at a pole's right edge has no right neighbour on the pole: the left one stands in."""
    geo = geometry(ROOF, h=32, w=512)
    pole = lambda o, d: cylinder(o, d, (4.8, 0.0), 0.3)  # noqa: E731
    wall = lambda o, d: plane(o, d, (-1, 0, 0), -10.8)  # noqa: E731
    r, _ = cast(geo, pole, wall, max_range_m=20)
    _, _, _, ok = _normals(geo, r)
    on_pole = (r > 0) & (r < 6)
    row = 16
    cols = np.flatnonzero(on_pole[row])
    assert len(cols) >= 3 and ok[row, cols].all(), "edge pixels of the pole lost their normals"


def test_azimuth_wraps_around_the_image_edge():
    """Rolling the columns rolls the normals: column W-1's right neighbour is column 0."""
    geo = geometry(ROOF, h=16, w=256, shifts=np.zeros(16, int))
    wall = lambda o, d: plane(o, d, (-1, 0.3, 0), -5.0)  # noqa: E731  # straddles column 0 (+x)
    r, truth = cast(geo, wall, max_range_m=30)
    p, valid, n, ok = _normals(geo, r)
    assert ok[:, -1].all() and ok[:, 0].all()
    assert angle_deg(n[:, :, -1], truth[:, :, -1]).max() < 0.5
    for k in (1, 7, 100):
        rolled = [np.roll(a, k, axis=-1) for a in (p, valid, geo.sensor_range(r.astype(np.float32)))]
        n2, ok2 = normals_planar(*rolled, rays=np.roll(geo.direction, k, axis=-1))
        assert np.array_equal(ok2, np.roll(ok, k, axis=-1))
        np.testing.assert_allclose(n2, np.roll(n, k, axis=-1), atol=1e-6)


def test_missing_returns_give_no_normal_and_no_nan():
    geo = geometry(ROOF, h=32, w=256)
    r, truth = cast(geo, lambda o, d: plane(o, d, (0, 0, 1), 0.0), max_range_m=30)
    rng = np.random.default_rng(0)
    r[rng.random(r.shape) < 0.3] = 0.0
    r[10:12, 50:60] = 0.0
    _, valid, n, ok = _normals(geo, r)
    assert np.isfinite(n).all()
    assert not ok[~valid].any() and (n[:, ~ok] == 0).all()
    err = angle_deg(n[:, ok], truth[:, ok])
    assert err.max() < 0.5
    # a pixel with every neighbour missing has no normal
    r2 = np.zeros_like(r)
    r2[5, 5] = 4.0
    _, _, _, ok_alone = _normals(geo, r2)
    assert not ok_alone.any()


def test_surface_normals_hw3_api_masks_nan_points():
    geo = geometry(ROOF, h=16, w=128)
    r, truth = cast(geo, lambda o, d: plane(o, d, (-1, 0, 0), -6.0), max_range_m=30)
    p = np.moveaxis(geo.points(r.astype(np.float32)), 0, 2).copy()
    valid = r > 0
    p[3, 4] = np.nan
    p[7, 8] = np.inf
    for method in ("forward", "scharr"):
        n, ok = surface_normals(p, valid, method, viewpoint=ROOF[:3, 3])
        assert n.shape == p.shape and n.dtype == np.float32 and np.isfinite(n).all()
        assert not ok[3, 4] and not ok[7, 8]
        assert angle_deg(np.moveaxis(n, 2, 0)[:, ok], truth[:, ok]).max() < 0.5


def test_bad_arguments_are_typed_errors():
    with pytest.raises(PreprocessError, match="unknown normals method"):
        surface_normals(np.zeros((4, 8, 3), np.float32), np.zeros((4, 8), bool), "sobel")
    with pytest.raises(PreprocessError, match=r"\(H, W, 3\)"):
        surface_normals(np.zeros((4, 8), np.float32), np.zeros((4, 8), bool))


@pytest.mark.parametrize("method", ["forward", "scharr"])
def test_row_blocks_give_the_same_normals_as_one_block(method):
    geo = geometry(ROOF, h=40, w=128)
    pole = lambda o, d: cylinder(o, d, (3.0, 0.5), 0.3)  # noqa: E731
    ground = lambda o, d: plane(o, d, (0, 0, 1), 0.0)  # noqa: E731
    r, _ = cast(geo, pole, ground, max_range_m=30)
    r32 = r.astype(np.float32)
    valid = r32 > 0
    args = (geo.points(r32, valid), valid, geo.sensor_range(r32, valid), method)
    n1, ok1 = normals_planar(*args, rays=geo.direction, tile_rows=40)
    for rows in (1, 3, 16):
        n2, ok2 = normals_planar(*args, rays=geo.direction, tile_rows=rows)
        assert np.array_equal(ok1, ok2), rows
        np.testing.assert_allclose(n2, n1, atol=1e-6)
