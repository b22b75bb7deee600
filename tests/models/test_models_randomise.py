"""Domain randomisation: each transformation does what it says; removed returns become no-returns."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from models_synth import synthetic_scan
from test_models_pipeline import _cfg

from forksense.contracts.classes import IGNORE_ID
from forksense.lidar.preprocessing import preprocess_points
from models.randomise import RandomiseConfig, dropout_mask, mount_pose, randomise, reflectivity
from models.train import Trainer


@pytest.fixture
def scan():
    xyz, refl, labels = synthetic_scan(5)
    ext = np.eye(4)
    ext[2, 3] = 1.5
    return preprocess_points(xyz, refl, ext), labels


def test_reflectivity_gain_and_gamma():
    r = np.array([0.0, 51.0, 255.0], np.float32)
    np.testing.assert_allclose(reflectivity(r, 1.0, 1.0), r, atol=1e-4)
    np.testing.assert_allclose(reflectivity(r, 0.5, 1.0), r * 0.5, atol=1e-3)
    np.testing.assert_allclose(reflectivity(r, 1.0, 2.0), [0.0, 255 * 0.2**2, 255.0], atol=1e-3)
    assert reflectivity(r, 3.0, 1.0).max() == 255.0  # clipped to 8 bits


def test_mount_pose_tilts_the_ground_by_the_angle_and_shifts_height(scan):
    p, labels = scan
    ground = p.valid & (labels == 5)
    planes = mount_pose(p, np.radians(2.0), 0.0, 0.1)
    # a flat ground (z = 0, normal +z) rolled by 2 deg: its normal is 2 deg off vertical
    nz = planes["nz"][ground & p.normal_valid]
    assert np.degrees(np.arccos(np.median(nz))) == pytest.approx(2.0, abs=0.2)
    norm_before = np.sqrt(p.x**2 + p.y**2 + p.z**2)[ground]
    norm_after = np.sqrt(planes["x"] ** 2 + planes["y"] ** 2 + (planes["z"] - 0.1) ** 2)[ground]
    np.testing.assert_allclose(norm_after, norm_before, rtol=1e-5)  # a rotation about the origin


def test_removed_returns_become_no_returns_and_unlabeled(scan):
    p, labels = scan
    cfg = RandomiseConfig(probability=1.0, pixel_dropout=0.5, beam_dropout=0.2)
    out, lab = randomise(p, labels, cfg, np.random.default_rng(0))
    removed = p.valid & ~out.valid
    assert removed.sum() > 0.05 * p.valid.sum()
    assert not (out.valid & ~p.valid).any()  # nothing appears where there was no return
    for name in ("x", "y", "z", "range", "reflectivity", "nx", "ny", "nz"):
        assert np.all(getattr(out, name)[~out.valid] == 0)
    assert np.all(lab[removed] == IGNORE_ID) and np.array_equal(lab[out.valid], labels[out.valid])


def test_beam_dropout_removes_whole_rows():
    cfg = RandomiseConfig(pixel_dropout=0.0, beam_dropout=0.5)
    drop = dropout_mask((64, 32), cfg, np.random.default_rng(1))
    rows = drop.any(axis=1)
    assert 10 < rows.sum() < 54 and np.all(drop[rows])


def test_same_rng_same_draw_and_probability_zero_is_identity(scan):
    p, labels = scan
    cfg = RandomiseConfig(probability=1.0)
    a, _ = randomise(p, labels, cfg, np.random.default_rng(7))
    b, _ = randomise(p, labels, cfg, np.random.default_rng(7))
    assert np.array_equal(a.reflectivity, b.reflectivity) and np.array_equal(a.z, b.z)
    same, lab = randomise(p, labels, RandomiseConfig(probability=0.0), np.random.default_rng(7))
    assert same is p and lab is labels


def test_training_with_randomisation_person_sampling_and_bf16(tiny_kitti, tmp_path):
    cfg = _cfg(
        tiny_kitti,
        tmp_path / "run",
        data={"root": str(tiny_kitti), "crop_width": 32, "randomise": {}, "person_frame_weight": 4.0},
        optim={"batch_size": 2, "epochs": 1, "autocast": "bf16"},
    )
    trainer = Trainer(cfg, progress=False)
    assert isinstance(trainer.train_loader.sampler, torch.utils.data.WeightedRandomSampler)
    assert trainer.person_frames == 4  # every tiny scan holds a person
    assert trainer.train_set.randomise_cfg == RandomiseConfig()
    result = trainer.run()
    assert result["epochs"] == 1 and np.isfinite(trainer.history[0]["train_loss"])
