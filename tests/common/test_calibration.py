"""Mount calibration: the ground-plane fit, and `forksense calibrate` on synthetic and real recordings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from forksense.lidar.calibration import CalibrationError, fit_ground, mount_from_ground
from forksense.lidar.geometry import mount_transform, transform_points
from forksense.lidar.mounts import load_mounts
from services.ingest.calibrate import calibrate, sensor_points, write_mounts


def _plane_points(normal, height, n=20_000, noise=0.01, clutter=0.3, seed=0):
    rng = np.random.default_rng(seed)
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    u = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    a, b = rng.uniform(-20, 20, (2, n))
    pts = -height * normal + a[:, None] * u + b[:, None] * v + rng.normal(0, noise, (n, 1)) * normal
    junk = rng.uniform(-10, 10, (int(clutter * n), 3))  # trees, walls: not the ground
    return np.concatenate([pts, junk])


@pytest.mark.parametrize("normal", [(0, 0, 1), (0.3, -0.1, 0.95), (-0.3, 0.0, -0.95)])
def test_fit_ground_finds_the_plane_and_orients_it_to_the_sensor(normal):
    fit = fit_ground(_plane_points(normal, 2.5))
    want = np.asarray(normal) / np.linalg.norm(normal)
    assert np.dot(fit.normal, want) > 0.9999 and fit.height_m == pytest.approx(2.5, abs=0.01)
    assert fit.residual_m == pytest.approx(0.01, abs=0.005)


def test_mount_from_ground_puts_the_ground_at_z0():
    pts = _plane_points((-0.3, 0.02, -0.95), 3.1, clutter=0)  # upside down, pitched: the OS-0 of the data
    fit = fit_ground(pts)
    m = mount_from_ground(fit, yaw_deg=90.0, x_m=1.0, y_m=-0.5)
    z = transform_points(pts, m.transform())[:, 2]
    assert np.abs(z).max() < 0.06 and abs(np.median(z)) < 0.005
    assert m.xyz_m[:2] == (1.0, -0.5) and m.rpy_deg[2] == 90.0


def test_too_few_points_is_one_line():
    with pytest.raises(CalibrationError, match="too few"):
        fit_ground(np.zeros((10, 3)))


@pytest.mark.parametrize(
    "kind, columns, rpy",
    [("osf", 1024, (4.0, -12.0, 0.0)), ("pcap", 2048, (178.0, 10.0, 0.0)), ("osf", 2048, (0.0, 16.0, 0.0))],
)
def test_calibrate_recovers_a_known_mount(tmp_path, synthetic_ouster, kind, columns, rpy):
    true = mount_transform((1.2, 0.3, 1.9), rpy)
    path = synthetic_ouster.write_ground_recording(tmp_path / f"g.{kind}", columns, 3, true)
    cals, mounts = calibrate(path, frames=3, names=["front"], yaw_deg=0.0, x_m=1.2, y_m=0.3)
    (c,) = cals
    assert c.frames == 3 and c.fit.height_m == pytest.approx(1.9, abs=0.01)
    np.testing.assert_allclose(c.mount.transform(), true, atol=0.005)
    write_mounts(tmp_path / "m.yaml", mounts, cals, path)
    assert load_mounts(tmp_path / "m.yaml")["front"].xyz_m[2] == pytest.approx(1.9, abs=0.01)


def _ground_z(path: Path, mounts: Path, names: list[str]) -> dict[str, float]:
    """Median |z| (vehicle frame) of each sensor's ground points after its calibrated mount."""
    clouds = sensor_points(path, 10, None, names)
    out = {}
    for _, (name, _, pts) in clouds.items():
        m = load_mounts(mounts)[name]
        pts = np.concatenate(pts)
        fit = fit_ground(pts)
        ground = np.abs(pts @ np.asarray(fit.normal) + fit.height_m) < fit_ground.__defaults__[0]
        out[name] = float(np.median(np.abs(transform_points(pts[ground], m.transform())[:, 2])))
    return out


def test_real_sensors_levelled(shared_data, tmp_path):
    """pose_delta_1_128.osf: an OS-0 upside down ~3.1 m up (162 deg) and an OS-1 pitched ~16 deg."""
    path = shared_data / "pose_delta_1_128.osf"
    cals, mounts = calibrate(path, names=["front", "rear_down"], mounts=Path("deploy/config/mounts.yaml"))
    write_mounts(tmp_path / "m.yaml", mounts, cals, path)
    front, rear = cals
    assert front.fit.tilt_deg == pytest.approx(162, abs=1.5) and front.fit.height_m == pytest.approx(
        3.1, abs=0.1
    )
    assert rear.fit.tilt_deg == pytest.approx(16, abs=1.5)
    assert all(c.fit.residual_m < 0.05 for c in cals)
    z = _ground_z(path, tmp_path / "m.yaml", ["front", "rear_down"])
    assert max(z.values()) < 0.03, z  # ground at z = 0 within a few cm


def test_real_pcap_levelled(shared_data, tmp_path):
    path = shared_data / "OS-0-128-U1_v2.3.0_1024x10.pcap"
    cals, mounts = calibrate(path, names=["front"])
    write_mounts(tmp_path / "m.yaml", mounts, cals, path)
    assert cals[0].fit.residual_m < 0.05
    assert _ground_z(path, tmp_path / "m.yaml", ["front"])["front"] < 0.03


def test_cli_writes_a_mounts_file_and_prints_the_residual(tmp_path, synthetic_ouster, capsys):
    from services.cli import main

    path = synthetic_ouster.write_ground_recording(
        tmp_path / "g.osf", 1024, 2, mount_transform((0, 0, 2.0), (0, 5, 0))
    )
    assert (
        main(["calibrate", str(path), "--sensor", "front", "--out", str(tmp_path / "m.yaml"), "--x", "1.5"])
        == 0
    )
    out = capsys.readouterr().out
    assert "front (sn 992200000001): roll" in out and "residual" in out and "cm RMS" in out
    assert load_mounts(tmp_path / "m.yaml")["front"].xyz_m[0] == 1.5
    assert main(["calibrate", str(tmp_path / "missing.osf"), "--out", str(tmp_path / "x.yaml")]) == 2
    assert capsys.readouterr().err.strip().startswith("forksense calibrate: ")
