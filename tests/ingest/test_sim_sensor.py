"""The nominal OS0-128 model: its metadata parses in ouster-sdk, its rays are XYZLut's, mounts are right."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from ouster.sdk import core

from forksense.lidar.geometry import mount_transform
from services.ingest.sim.sensor import nominal_metadata, pose2d_transform, sensor_rays


def test_nominal_metadata_is_an_os0_128_by_the_datasheet():
    info = core.SensorInfo(nominal_metadata())
    assert (info.h, info.w) == (128, 2048)
    assert info.prod_line == "OS-0-128"
    alt = np.asarray(info.beam_altitude_angles)
    assert alt[0] == pytest.approx(45.75, abs=0.01) and alt[-1] == pytest.approx(-46.26, abs=0.01)
    spacing = -np.diff(alt)
    assert spacing.min() > 0.5 and spacing.max() < 0.95 and spacing.std() > 0.05  # uneven
    az = np.asarray(info.beam_azimuth_angles)
    assert 10.5 < np.abs(az).max() < 11.5
    shift = np.asarray(info.format.pixel_shift_by_row)
    np.testing.assert_array_equal(shift, np.rint(az * 2048 / 360).astype(int))
    assert info.lidar_to_sensor_transform[2, 3] == pytest.approx(36.18)
    np.testing.assert_allclose(np.diag(info.lidar_to_sensor_transform)[:3], [-1, -1, 1])


@pytest.mark.parametrize(("rows", "cols"), [(32, 512), (64, 1024)])
def test_reduced_resolutions_parse(rows, cols):
    info = core.SensorInfo(nominal_metadata(cols, rows))
    assert (info.h, info.w) == (rows, cols)


def test_unsupported_resolution_is_refused():
    with pytest.raises(ValueError, match="unsupported"):
        nominal_metadata(777, 128)


def test_rays_reproduce_xyzlut_for_any_range():
    meta = nominal_metadata(512, 32)
    rays = sensor_rays(meta)
    info = core.SensorInfo(meta)
    np.testing.assert_allclose(np.linalg.norm(rays.direction, axis=1), 1.0, atol=1e-9)
    rng = np.random.default_rng(0)
    range_mm = rng.integers(500, 80_000, size=(info.h, info.w)).astype(np.uint32)
    lut_xyz = core.XYZLut(info)(range_mm).reshape(-1, 3)
    ours = rays.origin_m + rays.direction * (range_mm.reshape(-1, 1) / 1000.0)
    assert np.abs(lut_xyz - ours).max() < 1e-6  # far below the 0.5 mm the task allows


def test_real_metadata_gives_its_own_rays(shared_data):
    meta = (shared_data / "OS-0-128-U1_v2.3.0_1024x10.json").read_text()
    rays = sensor_rays(meta)
    assert (rays.h, rays.w) == (128, 1024)
    legacy = json.loads(meta)["data_format"]  # this file is in the legacy (2.x) layout
    assert legacy["pixel_shift_by_row"] == list(rays.pixel_shift_by_row)


def test_positive_pitch_looks_down_and_yaw_turns_left():
    down = mount_transform((0, 0, 2.3), (0, 35, 0))[:3, :3] @ [1, 0, 0]
    assert down[2] == pytest.approx(-math.sin(math.radians(35)))
    back_down = mount_transform((0, 0, 2.3), (0, 35, 180))[:3, :3] @ [1, 0, 0]
    assert back_down[0] < -0.8 and back_down[2] < -0.5
    left = pose2d_transform(1.0, 2.0, math.pi / 2) @ [1, 0, 0, 1]
    np.testing.assert_allclose(left[:3], [1.0, 3.0, 0.0], atol=1e-12)


def test_simulator_renders_with_a_real_metadata_file(shared_data):
    from forksense.scenario import Scenario, YardSpec
    from services.ingest.sim.simulator import SimConfig, YardSimulator

    path = shared_data / "OS-0-128-U1_v2.3.0_1024x10.json"
    sim = YardSimulator(SimConfig(metadata_path=str(path)), 0, Scenario(name="real", yard=YardSpec(seed=2)))
    scan = sim.render("front", t_s=1.0)
    assert scan.shape == (128, 1024) and (scan.range_mm > 0).mean() > 0.15
    assert sim.metadata["front"] == path.read_text()
