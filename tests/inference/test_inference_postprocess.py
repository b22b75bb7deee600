"""Postprocess: argmax, confidence and labelled points agree with each other and with a reference."""

from __future__ import annotations

import numpy as np
import pytest

from services.inference.postprocess import classify, postprocess


def reference_softmax(logits):
    e = np.exp(logits - logits.max(axis=0, keepdims=True))
    return e / e.sum(axis=0, keepdims=True)


@pytest.fixture
def sample():
    rng = np.random.default_rng(3)
    k, h, w = 10, 8, 32
    logits = rng.normal(0, 3, (k, h, w)).astype(np.float32)
    logits[0] += 10  # the untrained ignore class would win everywhere if it were allowed to
    valid = (rng.random((h, w)) > 0.3).astype(np.uint8)
    xyz = rng.normal(0, 10, (3, h, w)).astype(np.float32)
    return logits, valid, xyz


def test_classify_matches_reference(sample):
    logits, _, _ = sample
    labels, conf = classify(logits, predict_ignore=True)
    p = reference_softmax(logits)
    assert (labels == p.argmax(axis=0)).all()
    np.testing.assert_allclose(conf.astype(np.float32), p.max(axis=0), rtol=1e-3)
    assert labels.dtype == np.uint8 and conf.dtype == np.float16


def test_ignore_class_never_predicted_by_default(sample):
    logits, _, _ = sample
    labels, conf = classify(logits)
    p = reference_softmax(logits[1:])
    assert labels.min() >= 1
    assert (labels == p.argmax(axis=0) + 1).all()
    np.testing.assert_allclose(conf.astype(np.float32), p.max(axis=0), rtol=1e-3)
    assert (conf >= np.float16(1 / 9) - 1e-3).all() and (conf <= 1).all()


def test_points_agree_with_label_image(sample):
    logits, valid, xyz = sample
    r = postprocess(logits, valid, xyz)
    assert (r.labels[valid == 0] == 0).all() and (r.confidence[valid == 0] == 0).all()
    assert (r.labels[valid == 1] > 0).all()
    n = int(valid.sum())
    assert r.points_xyz_m.shape == (n, 3) and r.points_xyz_m.dtype == np.float32
    assert r.point_labels.shape == (n,) and r.point_confidence.shape == (n,)
    # every point's xyz is found at the pixel whose label and confidence it carries
    rows, cols = np.nonzero(valid)
    np.testing.assert_array_equal(r.points_xyz_m, xyz[:, rows, cols].T)
    np.testing.assert_array_equal(r.point_labels, r.labels[rows, cols])
    np.testing.assert_array_equal(r.point_confidence, r.confidence[rows, cols])


def test_no_returns_gives_no_points(sample):
    logits, valid, xyz = sample
    r = postprocess(logits, np.zeros_like(valid), xyz)
    assert r.points_xyz_m.shape == (0, 3) and (r.labels == 0).all()


def test_shape_mismatch_is_a_clear_error(sample):
    logits, valid, xyz = sample
    with pytest.raises(ValueError, match="do not agree"):
        postprocess(logits, valid[:, :-1], xyz)
    with pytest.raises(ValueError, match="K x H x W"):
        classify(logits[None])
