"""Label-free real-data checks: ground fit and levelling, the shares, flicker, per-seed summaries."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from forksense.lidar.preprocessing import Preprocessed
from models import commands
from models.evaluate import card_metrics, seed_summary
from models.realcheck import Checks, check_all, fit_plane, levelling

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "ouster"


def _tilted_ground(normal, height, n=4000, seed=0):
    """Points of a plane n.p + height = 0 (n towards the origin) plus clutter above it."""
    rng = np.random.default_rng(seed)
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    u = np.cross(n, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    a, b = rng.uniform(-15, 15, (2, 4000))
    ground = a[:, None] * u + b[:, None] * v - height * n + rng.normal(0, 0.01, (4000, 3))
    clutter = rng.uniform(-10, 10, (1000, 3))
    return np.concatenate([ground, clutter]), n


@pytest.mark.parametrize("normal", [(0, 0, 1), (0.1, -0.2, 1), (0.05, 0.3, -0.95)])
def test_fit_plane_and_levelling_put_the_ground_at_zero(normal):
    pts, n = _tilted_ground(normal, 2.5)
    fit = fit_plane(pts)
    assert fit.height_m == pytest.approx(2.5, abs=0.02) and fit.inliers >= 3900
    assert abs(float(np.asarray(fit.normal) @ n)) == pytest.approx(1.0, abs=1e-3)
    t = levelling(fit)
    ground = pts[:4000] @ t[:3, :3].T + t[:3, 3]
    assert np.median(np.abs(ground[:, 2])) < 0.02  # levelled: the ground at z = 0
    assert t[2, 3] == pytest.approx(2.5, abs=0.02)  # the sensor 2.5 m above it


def _scan(z):
    h, w = z.shape
    zero = np.zeros((h, w), np.float32)
    xs = np.full((h, w), 5.0, np.float32)
    return Preprocessed(xs, zero, z.astype(np.float32), xs, zero, zero, zero, zero + 1, np.ones((h, w), bool))


def test_checks_count_the_shares_and_flicker():
    z = np.array([[0.0, 0.05, 1.0, 2.0], [0.1, -0.1, 4.0, 1.5]])
    labels = np.array([[5, 6, 9, 3], [5, 9, 1, 5]], np.uint8)  # one near-ground miss, one 0.5-3 m miss
    c = Checks()
    c.add_frame(_scan(z), labels, None)
    flipped = labels.copy()
    flipped[0, 0] = 9
    c.add_frame(_scan(z), flipped, (labels, np.ones_like(z, bool)))
    r = c.result()
    assert r["frames"] == 2 and r["returns"] == 16
    # near ground: frame 1 has 3 of 4 ground-labelled, frame 2 has 2 of 4
    assert r["near_ground_ground"] == pytest.approx(100 * 5 / 8, abs=1e-3)
    # 0.5-3 m: 1.0, 2.0 (person), 1.5 (labelled ground: a miss)
    assert r["above_non_ground"] == pytest.approx(100 * 4 / 6, abs=1e-3)
    assert r["person"] == pytest.approx(100 * 2 / 16, abs=1e-3)
    assert r["flicker"] == pytest.approx(100 * 1 / 8, abs=1e-3)


def test_seed_summary_mean_and_worst():
    a = {"miou": 80.0, "iou": {"person": 70.0, "car": 90.0}}
    b = {"miou": 60.0, "iou": {"person": 90.0, "car": 50.0}}
    s = seed_summary([a, b])
    assert (s["miou_mean"], s["miou_worst"]) == (70.0, 60.0)
    assert s["iou_mean"] == {"person": 80.0, "car": 70.0} and s["iou_worst"] == {"person": 70.0, "car": 50.0}


def test_card_metrics_from_seeds_and_real_checks():
    a = {"miou": 80.0, "iou": {"person": 70.0}}
    b = {"miou": 60.0, "iou": {"person": 90.0}}
    sensor = {"near_ground_ground": 97.5, "above_non_ground": 99.0, "person": 0.2}
    real = [
        {"recording": "a.osf", "sensors": {"s0": sensor, "s1": {**sensor, "person": 1.5, "flicker": None}}},
        {"recording": "b.pcap", "sensors": {"s": {**sensor, "near_ground_ground": 91.0}}},
        {"recording": "c.pcap", "error": "cannot run"},
    ]
    m = card_metrics({"per_data": [a, b], "summary": seed_summary([a, b]), "real": real})
    assert (m["test_miou_mean"], m["test_miou_worst"]) == (70.0, 60.0)
    assert (m["test_iou_person_mean"], m["test_iou_person_worst"]) == (80.0, 70.0)
    real_keys = ("real_near_ground_min", "real_above_non_ground_min", "real_person_max")
    assert tuple(m[k] for k in real_keys) == (91.0, 99.0, 1.5)
    assert card_metrics(a) == {"test_miou": 80.0, "test_iou_person": 70.0}
    with pytest.raises(KeyError):
        card_metrics({"model": "m"})


def test_evaluate_several_datasets_prints_mean_and_worst(tiny_kitti, tmp_path, capsys):
    import torch

    from models.network import SegmentationNet
    from models.train import _checkpoint

    torch.manual_seed(0)
    model = SegmentationNet("shufflenet_xs", 10)
    opt = torch.optim.Adam(model.parameters())
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt)
    from test_models_pipeline import SPEC, _cfg

    ckpt = _checkpoint(model, opt, sched, 0, 0.0, SPEC, _cfg(tiny_kitti, tmp_path), [])
    torch.save(ckpt, tmp_path / "m.pt")
    parser = argparse.ArgumentParser()
    commands.register(parser.add_subparsers())
    args = parser.parse_args(
        ["evaluate", "--model", str(tmp_path / "m.pt"), "--data", str(tiny_kitti), str(tiny_kitti)]
        + ["--split", "test", "--json"]
    )
    assert args.func(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert len(doc["per_data"]) == 2 and doc["summary"]["datasets"] == 2
    assert doc["summary"]["miou_mean"] == pytest.approx(doc["per_data"][0]["miou"])


@pytest.mark.skipif(not REAL.is_dir(), reason=f"real Ouster recordings not found at {REAL}")
def test_real_recordings_are_levelled_and_checked():
    from models.evaluate import load_model

    results = {r["recording"]: r for r in check_all(load_model(None), REAL, max_frames=1)}
    osf = results["pose_delta_1_128.osf"]["sensors"]
    fits = sorted(s["ground_fit"]["tilt_deg"] for s in osf.values())
    assert fits[0] == pytest.approx(16, abs=2) and fits[1] == pytest.approx(162, abs=2)  # as documented
    for s in osf.values():
        assert s["frames"] == 1 and s["flicker"] is None and 0 <= s["person"] <= 100
        assert s["near_ground_ground"] is not None and s["above_non_ground"] is not None
