"""The point-wise evaluator against hand-computed confusion matrices (official SemanticKITTI rules)."""

from __future__ import annotations

import numpy as np
import pytest

from models.metrics import confusion, report, scores


def test_hand_computed_confusion_and_ious():
    # 4 classes: 0 ignored, 1..3 real. Class 3 appears in neither prediction nor ground truth.
    gt = np.array([1, 1, 1, 2, 2, 0, 0, 1])
    pred = np.array([1, 1, 2, 2, 1, 2, 1, 0])
    conf = confusion(pred, gt, 4)
    assert conf[1, 1] == 2 and conf[2, 1] == 1 and conf[0, 1] == 1  # conf[pred, gt]
    assert conf[2, 2] == 1 and conf[1, 2] == 1
    s = scores(conf)
    # ground truth 0 dropped (2 points) whatever was predicted: 6 points scored
    assert s["points"] == 6
    # class 1: TP 2, FP 1 (a gt-2 point), FN 2 (one predicted 2, one predicted 0) -> 2/5
    # class 2: TP 1, FP 1, FN 1 -> 1/3;  class 3: absent from both -> 0, still in the mean
    assert s["iou"][1] == pytest.approx(2 / 5)
    assert s["iou"][2] == pytest.approx(1 / 3)
    assert s["iou"][3] == 0.0
    assert s["miou"] == pytest.approx((2 / 5 + 1 / 3 + 0) / 3)
    # accuracy: TP 3 over points predicted as an included class (5: the one predicted 0 is left out)
    assert s["accuracy"] == pytest.approx(3 / 5)


def test_report_is_percent_by_class_name():
    gt = np.array([3, 3, 5, 7])
    pred = np.array([3, 3, 5, 5])
    r = report(confusion(pred, gt, 10))
    assert r["iou"]["person"] == 100.0
    assert r["iou"]["driveable_ground"] == 50.0
    assert r["iou"]["lane_marking"] == 0.0
    assert "unlabeled" not in r["iou"]
    assert r["points"] == 4
    assert r["miou"] == pytest.approx(round(100 * 1.5 / 9, 3))


def test_out_of_range_ids_rejected():
    with pytest.raises(ValueError, match="outside"):
        confusion(np.array([12]), np.array([1]), 10)
