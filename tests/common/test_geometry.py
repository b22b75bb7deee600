"""SensorGeometry, destagger and transforms against ouster-sdk and known rigid motions."""

from __future__ import annotations

import numpy as np
import pytest
from ouster.sdk import core
from preprocess_synth import geometry, mount

from forksense.lidar.geometry import (
    PreprocessError,
    SensorGeometry,
    check_extrinsics,
    destagger,
    transform_points,
)


def _default_info() -> core.SensorInfo:
    return core.SensorInfo.from_default(core.LidarMode._1024x10)  # OS-1-64: real shifts, no files needed


@pytest.mark.parametrize("dtype", [np.uint32, np.uint8, np.uint16, np.float64])
@pytest.mark.parametrize("inverse", [False, True])
def test_destagger_equals_ouster_sdk(dtype, inverse):
    info = _default_info()
    rng = np.random.default_rng(1)
    img = rng.integers(0, 250, (info.h, info.w)).astype(dtype)
    shifts = info.format.pixel_shift_by_row
    expected = core.destagger(info, img, inverse=inverse)
    assert np.array_equal(destagger(img, shifts, inverse=inverse), expected)


def test_destagger_of_point_images_and_round_trip():
    info = _default_info()
    xyz = np.random.default_rng(2).normal(size=(info.h, info.w, 3))
    shifts = info.format.pixel_shift_by_row
    assert np.array_equal(destagger(xyz, shifts), core.destagger(info, xyz))
    assert np.array_equal(destagger(destagger(xyz, shifts), shifts, inverse=True), xyz)


def test_destagger_rejects_mismatched_shapes():
    with pytest.raises(PreprocessError, match="pixel shifts"):
        destagger(np.zeros((4, 8)), [0, 1, 2])
    geo = geometry(h=8, w=16)
    with pytest.raises(PreprocessError, match="8x16"):
        geo.destagger(np.zeros((8, 15), np.uint32))


def test_transform_points_known_rotation_and_translation():
    T = mount(x=1.0, y=2.0, z=3.0, yaw_deg=90)  # x -> y
    pts = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    out = transform_points(pts, T)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, [[1, 3, 3], [0, 2, 3], [1, 2, 4]], atol=1e-6)
    pitched = transform_points(np.array([1.0, 0, 0]), mount(pitch_deg=90))  # forward -> down
    np.testing.assert_allclose(pitched, [0, 0, -1], atol=1e-12)


@pytest.mark.parametrize(
    "T", [np.eye(4), mount(x=0.8, z=2.3), mount(x=-0.4, y=0.1, z=2.2, yaw_deg=180, pitch_deg=35)]
)
def test_from_metadata_equals_xyzlut_destagger_extrinsics(T):
    info = _default_info()
    geo = SensorGeometry.from_metadata(info.to_json_string(), T)
    rng = np.random.default_rng(3)
    range_mm = rng.integers(0, 120_000, (info.h, info.w)).astype(np.uint32)
    range_mm[rng.random(range_mm.shape) < 0.2] = 0
    expected = transform_points(core.destagger(info, core.XYZLut(info)(range_mm)), T)
    r_m = geo.destagger(range_mm).astype(np.float32) / 1000
    valid = r_m > 0
    got = np.moveaxis(geo.points(r_m, valid), 0, 2)
    np.testing.assert_allclose(got[valid], expected[valid], atol=1e-4)
    assert (got[~valid] == 0).all()
    sensor_xyz = core.destagger(info, core.XYZLut(info)(range_mm))
    np.testing.assert_allclose(
        geo.sensor_range(r_m, valid), np.linalg.norm(sensor_xyz, axis=-1) * valid, atol=1e-4
    )


def test_from_metadata_of_the_real_os0_128(shared_data):
    meta = (shared_data / "imu_zm_no_lidar_0.json").read_text()
    T = mount(x=0.8, z=2.3)
    geo = SensorGeometry.from_metadata(meta, T)
    assert (geo.height, geo.width) == (128, 2048)
    assert np.allclose(np.linalg.norm(geo.direction, axis=0), 1.0, atol=1e-6)
    info = core.SensorInfo(meta)
    assert list(geo.pixel_shift_by_row) == list(info.format.pixel_shift_by_row)
    np.testing.assert_allclose(geo.sensor_origin, [0.8, 0, 2.3])


def test_extrinsics_folded_into_the_lookup():
    """A ray straight ahead at 10 m, sensor yawed 90 deg left and mounted at (1, 0, 2): (1, 10, 2)."""
    geo = geometry(mount(x=1.0, z=2.0, yaw_deg=90), h=3, w=8, top_deg=10, bottom_deg=-10, shifts=[0, 0, 0])
    r = np.zeros((3, 8), np.float32)
    r[1, 0] = 10.0  # middle row is 0 deg elevation, column 0 is azimuth 0 (sensor +x)
    p = geo.points(r)
    np.testing.assert_allclose(p[:, 1, 0], [1.0, 10.0, 2.0], atol=1e-5)
    assert (p[:, r == 0] == 0).all()


@pytest.mark.parametrize(
    "T,match",
    [
        (np.eye(3), "4x4"),
        (np.diag([1.0, 1.0, 1.0, 1.0]) * 2, "orthonormal"),
        (np.diag([1.0, -1.0, 1.0, 1.0]), "orthonormal"),
        (np.full((4, 4), np.nan), "NaN"),
    ],
)
def test_bad_extrinsics_are_typed_errors(T, match):
    with pytest.raises(PreprocessError, match=match):
        check_extrinsics(T)


def test_bad_metadata_is_a_typed_error():
    with pytest.raises(PreprocessError, match="cannot read sensor metadata"):
        SensorGeometry.from_metadata("{not json", np.eye(4))
