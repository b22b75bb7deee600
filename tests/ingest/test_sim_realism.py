"""The sim-vs-real measurements (services/ingest/sim/realism.py): distances, the ground fit, the mount
rebuilt from a fitted plane, and the real recordings' levels that calibration.yaml quotes."""

from __future__ import annotations

import numpy as np
import pytest

from services.ingest.sim import realism


def test_wasserstein_and_ks_of_known_samples():
    rng = np.random.default_rng(0)
    a = rng.normal(10.0, 2.0, 5000)
    assert realism.wasserstein(a, a + 3.0) == pytest.approx(3.0, abs=1e-6)
    assert realism.ks(a, a) == 0.0
    assert realism.ks(a, a + 100.0) == pytest.approx(1.0)
    assert np.isnan(realism.wasserstein(a, np.array([])))


def test_ground_fit_ignores_a_wall_and_finds_the_tilted_ground():
    rng = np.random.default_rng(1)
    tilt = np.deg2rad(16.0)
    n_true = np.array([np.sin(tilt), 0.0, np.cos(tilt)])
    ground = rng.uniform(-15, 15, (6000, 3))
    ground -= np.outer(ground @ n_true + 3.0, n_true)  # on n . x + 3 = 0: the sensor 3 m above it
    wall = np.column_stack([np.full(9000, 6.0), rng.uniform(-15, 15, 9000), rng.uniform(-4, 8, 9000)])
    n, d = realism.fit_ground(np.concatenate([ground, wall]))
    assert abs(n @ n_true) > 0.999 and d == pytest.approx(3.0, abs=0.05)


def test_mount_from_plane_puts_the_sensor_level_at_its_height():
    n = np.array([-0.3, -0.02, -0.95])
    n /= np.linalg.norm(n)
    m = realism.mount_from_plane(n, 3.1)
    np.testing.assert_allclose(m[:3, :3] @ n, [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-9)
    assert m[2, 3] == pytest.approx(3.1)


def test_real_recording_levels_are_the_calibrated_ones(shared_data):
    """calibration.yaml quotes R1 (pose_delta_1_128.osf, OS-0): all-returns reflectivity 1/3/8/14/25."""
    from forksense.lidar.ouster_io import open_recording

    with open_recording(shared_data / "pose_delta_1_128.osf") as rec:
        k, scan = next(iter(rec))
    valid = scan.range_mm > 0
    np.testing.assert_allclose(
        np.percentile(scan.reflectivity[valid], [5, 25, 50, 75, 95]), [1, 3, 8, 14, 25]
    )
    assert valid.mean() == pytest.approx(0.42, abs=0.01) and scan.range_mm[valid].min() >= 500
