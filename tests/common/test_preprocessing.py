"""The preprocessing facade: range images and point images to Preprocessed, packing, statistics."""

from __future__ import annotations

import numpy as np
import pytest
from ouster.sdk import core
from preprocess_synth import angle_deg, cast, cylinder, geometry, mount, plane

from forksense.contracts.modelcard import InputSpec
from forksense.lidar.geometry import PreprocessError, SensorGeometry, destagger, transform_points
from forksense.lidar.preprocessing import (
    NPZ_ARRAYS,
    Preprocessed,
    input_stats,
    pack,
    preprocess_points,
    preprocess_ranges,
)

ROOF = mount(x=0.8, z=2.3)
H, W = 32, 256


def _scene(geo):
    ground = lambda o, d: plane(o, d, (0, 0, 1), 0.0)  # noqa: E731
    pole = lambda o, d: cylinder(o, d, (4.0, 1.0), 0.3)  # noqa: E731
    return cast(geo, ground, pole, max_range_m=40)


def _staggered_scan(geo, r_m):
    """What the sensor would send: range in mm and a reflectivity pattern, both staggered."""
    range_mm = np.round(r_m * 1000).astype(np.uint32)
    refl = ((np.arange(H)[:, None] * 7 + np.arange(W)[None]) % 200).astype(np.uint8)
    shifts = geo.pixel_shift_by_row
    return destagger(range_mm, shifts, inverse=True), destagger(refl, shifts, inverse=True), refl


def test_ranges_round_trip_image_to_points_and_back():
    geo = geometry(ROOF, h=H, w=W)
    r_m, truth_n = _scene(geo)
    range_mm, refl_stag, refl = _staggered_scan(geo, r_m)
    p = preprocess_ranges(range_mm, refl_stag, geo)
    valid = r_m > 0
    assert np.array_equal(p.valid, valid) and p.invalid_returns == 0
    np.testing.assert_allclose(p.range[valid], np.round(r_m * 1000)[valid] / 1000, atol=1e-5)
    # back to the sensor frame, then to (row, column) by the nominal sensor's angles
    xyz_s = transform_points(np.stack([p.x, p.y, p.z], -1)[valid], np.linalg.inv(ROOF))
    az = np.mod(-np.arctan2(xyz_s[:, 1], xyz_s[:, 0]), 2 * np.pi)
    alt = np.degrees(np.arcsin(xyz_s[:, 2] / np.linalg.norm(xyz_s, axis=1)))
    rows, cols = np.nonzero(valid)
    assert np.array_equal(np.round(az * W / (2 * np.pi)).astype(int) % W, cols)
    assert np.array_equal(np.round((45 - alt) * (H - 1) / 90).astype(int), rows)
    assert np.array_equal(p.reflectivity, np.where(valid, refl, 0).astype(np.float32))
    assert (
        np.percentile(
            angle_deg(np.stack([p.nx, p.ny, p.nz])[:, p.normal_valid], truth_n[:, p.normal_valid]), 90
        )
        < 2
    )


def test_points_path_matches_the_ranges_path():
    geo = geometry(ROOF, h=H, w=W, shifts=np.zeros(H, int))
    r_m, _ = _scene(geo)
    range_mm, refl_stag, refl = _staggered_scan(geo, r_m)
    a = preprocess_ranges(range_mm, refl_stag, geo)
    sensor_dirs = np.moveaxis(geo.direction, 0, 2).astype(np.float64) @ ROOF[:3, :3]  # R^T d
    xyz_s = sensor_dirs * (np.round(r_m * 1000) / 1000)[..., None]
    b = preprocess_points(xyz_s.astype(np.float32), refl, ROOF)
    for name in NPZ_ARRAYS:
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=2e-4, err_msg=name)


def test_every_array_is_zero_where_not_valid_and_dtypes_are_fixed():
    geo = geometry(ROOF, h=H, w=W)
    r_m, _ = _scene(geo)
    p = preprocess_ranges(*_staggered_scan(geo, r_m)[:2], geo)
    assert (~p.valid).sum() > 100
    for name, arr in p.as_npz_dict().items():
        assert arr.shape == (H, W)
        assert arr.dtype == (bool if name == "valid" else np.float32), name
        if name != "valid":
            assert (arr[~p.valid] == 0).all(), name
            assert np.isfinite(arr).all(), name
    assert list(p.as_npz_dict()) == ["x", "y", "z", "range", "reflectivity", "nx", "ny", "nz", "valid"]


def test_all_zero_scan_is_all_invalid_not_an_error():
    geo = geometry(ROOF, h=H, w=W)
    p = preprocess_ranges(np.zeros((H, W), np.uint32), np.zeros((H, W), np.uint8), geo)
    assert not p.valid.any() and not p.normal_valid.any() and p.invalid_returns == 0
    assert all((a == 0).all() for a in p.as_npz_dict().values())
    q = preprocess_points(np.zeros((H, W, 3), np.float32), np.zeros((H, W), np.uint8), ROOF)
    assert not q.valid.any()


def test_nan_and_inf_are_masked_and_counted():
    geo = geometry(ROOF, h=H, w=W)
    r_m, _ = _scene(geo)
    r = destagger(r_m * 1000, geo.pixel_shift_by_row, inverse=True).astype(np.float32)
    r[0, :5] = np.nan
    r[1, :3] = np.inf
    r[2, 0] = -5.0
    p = preprocess_ranges(r, np.zeros((H, W), np.uint8), geo)
    assert p.invalid_returns == 9
    assert all(np.isfinite(a).all() for a in p.as_npz_dict().values())
    xyz = np.zeros((H, W, 3), np.float32)
    xyz[4, 4] = [np.nan, 1, 1]
    xyz[5, 5] = [1, np.inf, 1]
    xyz[6, 6] = [1, 2, 3]
    q = preprocess_points(xyz, np.full((H, W), 50, np.uint8), ROOF)
    assert q.invalid_returns == 2 and q.valid.sum() == 1
    assert all(np.isfinite(a).all() for a in q.as_npz_dict().values())


@pytest.mark.parametrize(
    "call,match",
    [
        (
            lambda g: preprocess_ranges(np.zeros((H, W + 1), np.uint32), np.zeros((H, W), np.uint8), g),
            "range image",
        ),
        (
            lambda g: preprocess_ranges(np.zeros((H, W), np.uint32), np.zeros((H - 1, W), np.uint8), g),
            "reflectivity",
        ),
        (
            lambda g: preprocess_points(np.zeros((H, W), np.float32), np.zeros((H, W), np.uint8), ROOF),
            r"\(H, W, 3\)",
        ),
        (lambda g: preprocess_points(np.zeros((H, W, 3)), np.zeros((H, W), np.uint8), np.eye(3)), "4x4"),
        (
            lambda g: preprocess_ranges(np.zeros((H, W), np.uint32), np.zeros((H, W), np.uint8), g, "sobel"),
            "method",
        ),
    ],
)
def test_mismatches_are_typed_errors(call, match):
    with pytest.raises(PreprocessError, match=match):
        call(geometry(ROOF, h=H, w=W))


def _spec(**kw):
    return InputSpec(height=H, width=W, **kw)


def test_pack_channel_order_normalisation_and_zero_at_no_return():
    geo = geometry(ROOF, h=H, w=W)
    r_m, _ = _scene(geo)
    p = preprocess_ranges(*_staggered_scan(geo, r_m)[:2], geo)
    channels = ("reflectivity", "z", "range", "nx")
    mean, std = (0.2, 1.0, 8.0, 0.1), (0.3, 2.0, 5.0, 0.5)
    spec = _spec(channels=channels, mean=mean, std=std, reflectivity_scale=100.0)
    out = pack(p, spec)
    assert out.shape == (4, H, W) and out.dtype == np.float32
    v = p.valid
    np.testing.assert_allclose(out[0][v], (p.reflectivity[v] / 100 - 0.2) / 0.3, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out[1][v], (p.z[v] - 1.0) / 2.0, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out[2][v], (p.range[v] - 8.0) / 5.0, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out[3][v], (p.nx[v] - 0.1) / 0.5, rtol=1e-5, atol=1e-5)
    assert (out[:, ~v] == 0).all()
    with pytest.raises(PreprocessError, match="the model takes"):
        pack(p, InputSpec(height=H * 2, width=W))


def spec_name(k):
    return InputSpec().channels[k]


def test_input_stats_normalise_training_data_to_zero_mean_unit_std():
    geo = geometry(ROOF, h=H, w=W)
    scans = []
    for dx in (0.0, 1.5, 3.0):
        r_m, _ = cast(geo, lambda o, d, dx=dx: plane(o, d, (-1, 0.2, 0), -6.0 - dx), max_range_m=40)
        scans.append(preprocess_ranges(*_staggered_scan(geo, r_m)[:2], geo))
    mean, std = input_stats(scans)
    assert len(mean) == len(std) == 8 and all(s > 0 for s in std)
    packed = np.concatenate([pack(p, _spec(mean=mean, std=std))[:, p.valid] for p in scans], axis=1)
    np.testing.assert_allclose(packed.mean(axis=1), 0, atol=1e-3)
    for k in range(len(std)):
        constant = np.ptp(packed[k]) < 1e-6  # such a channel gets std 1 and packs to 0
        assert (constant and np.abs(packed[k]).max() < 1e-3) or abs(packed[k].std() - 1) < 1e-3, spec_name(k)
    with pytest.raises(PreprocessError, match="no valid pixels"):
        input_stats([preprocess_points(np.zeros((H, W, 3)), np.zeros((H, W), np.uint8), ROOF)])


def test_npz_round_trip(tmp_path):
    geo = geometry(ROOF, h=H, w=W)
    r_m, _ = _scene(geo)
    p = preprocess_ranges(*_staggered_scan(geo, r_m)[:2], geo)
    np.savez_compressed(tmp_path / "f.npz", **p.as_npz_dict())
    with np.load(tmp_path / "f.npz") as z:
        assert sorted(z.files) == sorted(NPZ_ARRAYS)
        q = Preprocessed.from_npz_dict(z)
    assert np.array_equal(pack(p, _spec()), pack(q, _spec()))
    assert np.array_equal(q.normal_valid, p.normal_valid)


@pytest.mark.parametrize("name", ["pose_delta_1_128.osf", "OS-0-128-U1_v2.3.0_1024x10.pcap"])
def test_genuine_recordings_full_path(shared_data, name):
    from forksense.lidar.ouster_io import open_recording

    T = mount(x=0.8, z=2.3, pitch_deg=5)
    seen = 0
    with open_recording(shared_data / name) as rec:
        geos = [SensorGeometry.from_metadata(m, T) for m in rec.metadata_json]
        for index, scan in rec:
            info = rec.sensor_info[index]
            p = preprocess_ranges(scan.range_mm, scan.reflectivity, geos[index])
            seen += 1
            assert p.valid.mean() > 0.2
            assert all(np.isfinite(a).all() for a in p.as_npz_dict().values())
            expected = transform_points(core.destagger(info, core.XYZLut(info)(scan.range_mm)), T)
            got = np.stack([p.x, p.y, p.z], -1)
            np.testing.assert_allclose(got[p.valid], expected[p.valid], atol=1e-4)
            assert p.normal_valid.sum() > 0.5 * p.valid.sum()
            nn = np.sqrt(p.nx**2 + p.ny**2 + p.nz**2)
            np.testing.assert_allclose(nn[p.normal_valid], 1.0, atol=1e-5)
            assert np.isfinite(pack(p, InputSpec(height=info.h, width=info.w))).all()
    assert seen >= 1, f"{name}: no complete frame read"
