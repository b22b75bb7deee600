"""Augmentations keep the image layout and the 3D channels consistent."""

from __future__ import annotations

import numpy as np
import pytest
from models_synth import SENSOR_HEIGHT_M, synthetic_scan

from forksense.lidar.preprocessing import preprocess_points
from models.augment import azimuth_direction, crop, flip, roll


def _pre(seed=0):
    xyz, refl, labels = synthetic_scan(seed)
    ext = np.eye(4)
    ext[2, 3] = SENSOR_HEIGHT_M
    return preprocess_points(xyz, refl, ext), labels


def test_roll_equals_rotating_the_world():
    p, labels = _pre()
    d = azimuth_direction(p)
    assert d == -1.0  # the synthetic scan runs like an Ouster: azimuth falls with the column
    r, lab = roll(p, labels, 16, d)  # a quarter turn of 64 columns
    # the azimuth of each pixel's point should equal the column's azimuth in the rolled image
    az_img = np.arctan2(r.y, r.x)
    az_orig = np.arctan2(p.y, p.x)
    expected = np.roll(az_orig, 16, axis=1) + d * 2 * np.pi * 16 / 64
    ok = r.valid
    assert np.allclose(np.angle(np.exp(1j * (az_img - expected)))[ok], 0, atol=1e-5)
    # rolled columns keep their labels; z, range, nz untouched; normals rotate with the points
    assert np.array_equal(lab, np.roll(labels, 16, axis=1))
    assert np.array_equal(r.z, np.roll(p.z, 16, axis=1))
    n_dot_p = r.nx * r.x + r.ny * r.y
    assert np.allclose(n_dot_p, np.roll(p.nx * p.x + p.ny * p.y, 16, axis=1), atol=1e-4)
    assert np.all(r.x[~r.valid] == 0)


def test_flip_mirrors_and_negates_y():
    p, labels = _pre(1)
    f, lab = flip(p, labels)
    assert np.array_equal(f.y, -p.y[:, ::-1]) and np.array_equal(f.ny, -p.ny[:, ::-1])
    assert np.array_equal(f.x, p.x[:, ::-1]) and np.array_equal(lab, labels[:, ::-1])
    assert azimuth_direction(f) == -1.0  # a mirrored scan still runs the same way


@pytest.mark.parametrize("start", [0, 50])
def test_crop_wraps_around_the_seam(start):
    p, labels = _pre(2)
    c, lab = crop(p, labels, start, 24)
    cols = (start + np.arange(24)) % 64
    assert np.array_equal(c.range, p.range[:, cols]) and np.array_equal(lab, labels[:, cols])
