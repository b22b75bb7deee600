"""Postprocess: argmax, confidence and labelled points agree with each other and with a reference."""

from __future__ import annotations

import numpy as np
import pytest

from services.inference.postprocess import BatchRunner, classify, classify_batch, finish, postprocess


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


def test_batch_runner_runs_and_splits_per_sensor(sample):
    logits, valid, xyz = sample
    seen = []

    def run(batch):
        seen.append(batch.copy())
        return classify_batch(np.stack([logits, logits[::-1]]))  # a different result per batch item

    runner = BatchRunner(run)
    inputs = [np.full((8, 8, 32), 1.0, np.float32), np.full((8, 8, 32), 2.0, np.float32)]
    out = runner(inputs, [valid, valid], [xyz, xyz])
    assert out.ok and len(out.results) == 2
    assert seen[0].shape == (2, 8, 8, 32) and (seen[0][1] == 2).all()
    np.testing.assert_array_equal(out.results[0].labels, postprocess(logits, valid, xyz).labels)
    np.testing.assert_array_equal(out.results[1].labels, postprocess(logits[::-1], valid, xyz).labels)
    assert out.total_ms >= out.inference_ms >= 0


def test_runtime_error_makes_an_invalid_batch_and_the_runner_goes_on(sample):
    logits, valid, xyz = sample
    calls = []

    def run(batch):
        calls.append(batch.shape[0])
        if len(calls) == 1:
            raise RuntimeError("CUDA failure 700: illegal address\nmore detail")
        return classify_batch(logits[None].repeat(batch.shape[0], axis=0))

    runner = BatchRunner(run)
    x = [np.zeros((8, 8, 32), np.float32)]
    bad = runner(x, [valid], [xyz])
    assert not bad.ok and bad.results == ()
    assert bad.error == "RuntimeError: CUDA failure 700: illegal address"
    good = runner(x, [valid], [xyz])
    assert good.ok and len(good.results) == 1


@pytest.mark.parametrize(
    "run,inputs,match",
    [
        (lambda b: classify_batch(np.zeros((1, 10, 8, 32), np.float32)), 2, "1 results for a batch of 2"),
        (lambda b: classify_batch(np.zeros((2, 10, 4, 32), np.float32)), 2, "do not agree"),
    ],
)
def test_bad_model_outputs_fail_the_batch_only(sample, run, inputs, match):
    _, valid, xyz = sample
    out = BatchRunner(run)([np.zeros((8, 8, 32), np.float32)] * inputs, [valid] * inputs, [xyz] * inputs)
    assert not out.ok and match in out.error


def test_mismatched_input_shapes_fail_the_batch(sample):
    _, valid, xyz = sample
    out = BatchRunner(lambda b: classify_batch(b))(
        [np.zeros((8, 8, 32), np.float32), np.zeros((8, 4, 32), np.float32)], [valid] * 2, [xyz] * 2
    )
    assert not out.ok and out.error.startswith("ValueError")  # a mask that does not fit its image


def test_sensors_in_different_modes_run_one_call_per_width():
    """front at 1024 columns, rear at 2048: two model calls, results in the input order."""
    rng = np.random.default_rng(0)
    inputs = [rng.standard_normal((10, 4, w)).astype(np.float32) for w in (16, 32, 16)]
    masks = [np.ones((4, x.shape[2]), np.uint8) for x in inputs]
    xyzs = [np.ones((3, 4, x.shape[2]), np.float32) for x in inputs]
    calls = []

    def run(batch):
        calls.append(batch.shape)
        return classify_batch(batch)

    out = BatchRunner(run)(inputs, masks, xyzs)
    assert out.ok and calls == [(2, 10, 4, 16), (1, 10, 4, 32)]
    for x, r in zip(inputs, out.results, strict=True):
        np.testing.assert_array_equal(r.labels, classify(x)[0])


def test_finish_copies_and_masks(sample):
    logits, valid, xyz = sample
    labels, conf = classify(logits)
    keep = labels.copy(), conf.copy()
    r = finish(labels, conf, valid, xyz)
    labels[:] = 0  # a reused output buffer being overwritten by the next batch
    conf[:] = 0
    np.testing.assert_array_equal(r.labels, np.where(valid == 1, keep[0], 0))
    np.testing.assert_array_equal(r.confidence, np.where(valid == 1, keep[1], np.float16(0)))


def test_non_binary_valid_mask_is_a_mask_not_a_factor():
    # a mask value of 2 must not multiply the labels (person 3 -> other_ground 6) nor the confidence bits
    labels = np.full((2, 3), 3, np.uint8)
    confidence = np.full((2, 3), 0.75, np.float16)
    mask = np.array([[2, 0, 1], [255, 1, 0]], np.uint8)
    xyz = np.arange(18, dtype=np.float32).reshape(3, 2, 3)
    r = finish(labels, confidence, mask, xyz)
    assert r.point_labels.tolist() == [3, 3, 3, 3]
    assert r.point_confidence.tolist() == [0.75] * 4
    assert r.labels.tolist() == [[3, 0, 3], [3, 3, 0]]
