"""The compiled hot path against the numpy + OpenCV preprocessing it replaced (preprocess_reference.py):
same masks exactly, same values within float32 tolerance, on synthetic scans and a genuine recording."""

from __future__ import annotations

import numpy as np
import preprocess_reference as ref
import pytest
from preprocess_synth import cast, cylinder, geometry, mount, plane, sphere

from forksense.contracts.modelcard import InputSpec
from forksense.lidar.geometry import SensorGeometry
from forksense.lidar.normals import normals_planar
from forksense.lidar.preprocessing import pack, preprocess_ranges

FIELDS = ("x", "y", "z", "range", "reflectivity", "nx", "ny", "nz")


def _scene_mm(geo, seed=0):
    """Ground, a wall, a sphere and a pole, with dropouts, NaN-free: a scan in mm, sensor order."""
    rng = np.random.default_rng(seed)
    r, _ = cast(
        geo,
        lambda o, d: plane(o, d, (0, 0, 1), 0.0),
        lambda o, d: plane(o, d, (-1, 0, 0), -6.0),
        lambda o, d: sphere(o, d, (3.0, 2.0, 1.0), 0.8),
        lambda o, d: cylinder(o, d, (2.0, -1.5), 0.2),
        max_range_m=40,
    )
    mm = np.round(r * 1000).astype(np.uint32)
    mm[rng.random(mm.shape) < 0.05] = 0
    refl = rng.integers(0, 256, mm.shape).astype(np.uint8)
    shifts = geo.pixel_shift_by_row
    staggered = np.stack([np.roll(mm[i], -int(s)) for i, s in enumerate(shifts)])
    staggered_refl = np.stack([np.roll(refl[i], -int(s)) for i, s in enumerate(shifts)])
    return staggered, staggered_refl


def _assert_same(got, want, atol=2e-5):
    assert np.array_equal(got.valid, want["valid"])
    assert np.array_equal(got.normal_valid, want["normal_valid"]), (
        f"{np.count_nonzero(got.normal_valid != want['normal_valid'])} normal masks differ"
    )
    assert got.invalid_returns == want["invalid_returns"]
    for name in FIELDS:
        np.testing.assert_allclose(getattr(got, name), want[name], rtol=1e-5, atol=atol, err_msg=name)


@pytest.mark.parametrize("method", ["forward", "scharr"])
@pytest.mark.parametrize("staggered", [True, False])
def test_synthetic_scan_matches_reference(method, staggered):
    shifts = np.tile([0, 6, 12, 18], 8)
    geo = geometry(mount(x=0.8, z=2.3, pitch_deg=5), h=32, w=256, shifts=shifts)
    mm, refl = _scene_mm(geo)
    if not staggered:
        mm, refl = geo.destagger(mm), geo.destagger(refl)
    got = preprocess_ranges(mm, refl, geo, normals=method, staggered=staggered)
    want = ref.preprocess_ranges(mm, refl, geo, normals=method, staggered=staggered)
    _assert_same(got, want)
    spec = InputSpec(height=geo.height, width=geo.width, mean=(5, 0.3, 1, 0, 1, 0, 0, 0.5))
    np.testing.assert_allclose(pack(got, spec), ref.pack(got, spec), rtol=1e-5, atol=1e-5)


def test_float_ranges_with_nan_and_inf_match_reference():
    geo = geometry(mount(z=2.0), h=16, w=128)
    mm, refl = _scene_mm(geo, seed=3)
    f = mm.astype(np.float32)
    f[0, :5] = np.nan
    f[1, :3] = np.inf
    f[2, :2] = -5
    got = preprocess_ranges(f, refl, geo)
    want = ref.preprocess_ranges(f, refl, geo)
    assert got.invalid_returns == 10
    _assert_same(got, want)


@pytest.mark.parametrize("tile_rows", [1, 5, 16])
def test_normals_planar_matches_reference(tile_rows):
    geo = geometry(mount(x=0.5, z=1.8, yaw_deg=30), h=24, w=128)
    mm, _ = _scene_mm(geo, seed=1)
    r_m = geo.destagger(mm).astype(np.float32) * np.float32(0.001)
    valid = r_m > 0
    p = geo.points(r_m, valid)
    rng = geo.sensor_range(r_m, valid)
    for rays in (geo.direction, None):
        n, ok = normals_planar(p, valid, rng, rays=rays, viewpoint=geo.sensor_origin, tile_rows=tile_rows)
        n0, ok0 = ref.normals_planar(p, valid, rng, rays=rays, viewpoint=geo.sensor_origin)
        assert np.array_equal(ok, ok0)
        np.testing.assert_allclose(n, n0, atol=2e-5)


def test_genuine_recording_matches_reference(shared_data):
    from forksense.lidar.ouster_io import open_recording

    T = mount(x=0.8, z=2.3, pitch_deg=5)
    seen = 0
    with open_recording(shared_data / "pose_delta_1_128.osf") as rec:
        geos = [SensorGeometry.from_metadata(m, T) for m in rec.metadata_json]
        for index, scan in rec:
            geo = geos[index]
            got = preprocess_ranges(scan.range_mm, scan.reflectivity, geo)
            _assert_same(got, ref.preprocess_ranges(scan.range_mm, scan.reflectivity, geo), atol=1e-4)
            spec = InputSpec(height=geo.height, width=geo.width)
            np.testing.assert_allclose(pack(got, spec), ref.pack(got, spec), rtol=1e-5, atol=1e-5)
            seen += 1
            if seen == 2:
                break
    assert seen >= 1


def test_warm_up_compiles_what_a_scan_uses():
    """After kernels.warm_up (FrameBuilder calls it) a uint32/uint8 scan and its packing compile nothing."""
    from forksense.lidar import kernels

    kernels.warm_up(8)
    names = ("scan_kernel", "pack_kernel", "forward_normals")
    before = {k: len(getattr(kernels, k).signatures) for k in names}
    geo = geometry(mount(z=2.0), h=16, w=128)
    mm, refl = _scene_mm(geo)
    spec = InputSpec(height=16, width=128)
    pack(
        preprocess_ranges(mm, refl, geo, rel_jump=spec.normals_rel_jump, max_jump_m=spec.normals_max_jump_m),
        spec,
    )
    assert {k: len(getattr(kernels, k).signatures) for k in names} == before


@pytest.mark.parametrize("h,w", [(1, 1), (1, 5), (2, 3), (7, 2), (9, 33)])
def test_normals_on_small_noisy_images_match_reference(h, w):
    """Tiny and ragged images, random holes, depth jumps and duplicated points: every edge case at once."""
    rng = np.random.default_rng(h * 100 + w)
    for _ in range(5):
        p = rng.normal(0, 3, (3, h, w)).astype(np.float32)
        p[:, :, 1::3] = p[:, :, 0::3][:, :, : p[:, :, 1::3].shape[2]]  # duplicated points: no normal
        valid = rng.random((h, w)) < 0.8
        p *= valid
        r = np.sqrt((p * p).sum(axis=0)).astype(np.float32)
        rays = rng.normal(0, 1, (3, h, w)).astype(np.float32)
        n, ok = normals_planar(p, valid, r, rays=rays, max_jump_m=1.0, rel_jump=0.5)
        n0, ok0 = ref.normals_planar(p, valid, r, rays=rays, max_jump_m=1.0, rel_jump=0.5)
        assert np.array_equal(ok, ok0)
        np.testing.assert_allclose(n, n0, atol=1e-5)
