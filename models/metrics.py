"""Point-wise segmentation metrics, exactly as the official SemanticKITTI evaluator computes them.

semantic-kitti-api `np_ioueval.py` (docs/external.md, SemanticKITTI), reproduced on purpose:

- one confusion matrix over all points of all scans, `conf[pred, gt]`;
- points whose ground truth is an ignored class (here only IGNORE_ID = 0, "unlabeled") are dropped,
  whatever was predicted (`conf[:, ignore] = 0`);
- per class c: TP = conf[c, c], FP = row sum - TP, FN = column sum - TP, IoU = TP / (TP + FP + FN + eps);
  a point predicted as an ignored class on a labelled point counts as a false negative of its class;
- mIoU = mean of IoU over the included (non-ignored) classes; a class absent from both ground truth
  and prediction has IoU 0/eps = 0 and still counts in the mean (so a test set without, say, cars
  lowers the mean: report per-class IoU beside it);
- accuracy = sum(TP) / sum(TP + FP over included classes).

The authors' own evaluator scored image pixels, counted predictions on unlabeled pixels as false
positives and skipped absent classes; none of that is done here.
"""

from __future__ import annotations

import numpy as np

from forksense.contracts.classes import CLASSES, IGNORE_ID

EPS = 1e-15


def confusion(pred: np.ndarray, gt: np.ndarray, num_classes: int) -> np.ndarray:
    """conf[pred, gt] counts (int64, num_classes x num_classes) of two label arrays of equal size."""
    pred = np.asarray(pred).reshape(-1).astype(np.int64)
    gt = np.asarray(gt).reshape(-1).astype(np.int64)
    if pred.shape != gt.shape:
        raise ValueError(f"prediction has {pred.size} points, ground truth {gt.size}")
    for name, a in (("prediction", pred), ("ground truth", gt)):
        if a.size and (a.min() < 0 or a.max() >= num_classes):
            raise ValueError(f"{name} holds ids outside 0..{num_classes - 1}")
    flat = np.bincount(pred * num_classes + gt, minlength=num_classes * num_classes)
    return flat.reshape(num_classes, num_classes)


def scores(conf: np.ndarray, ignore: tuple[int, ...] = (IGNORE_ID,)) -> dict:
    """miou, accuracy (fractions), iou per class id (array), tp/fp/fn, points scored."""
    conf = np.array(conf, dtype=np.float64)
    num_classes = conf.shape[0]
    include = np.array([c not in ignore for c in range(num_classes)])
    conf[:, list(ignore)] = 0  # ground truth ignored: dropped whatever was predicted
    tp = np.diag(conf).copy()
    fp = conf.sum(axis=1) - tp
    fn = conf.sum(axis=0) - tp
    iou = tp / (tp + fp + fn + EPS)
    accuracy = tp.sum() / ((tp[include] + fp[include]).sum() + EPS)
    return {
        "miou": float(iou[include].mean()),
        "accuracy": float(accuracy),
        "iou": iou,
        "include": include,
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "points": int(conf.sum()),
    }


def report(conf: np.ndarray) -> dict:
    """The `forksense evaluate --json` object: miou, accuracy, iou (name -> value) in percent, points."""
    s = scores(conf)
    names = {c.id: c.name for c in CLASSES}
    iou = {
        names.get(i, str(i)): round(100.0 * float(v), 3) for i, v in enumerate(s["iou"]) if s["include"][i]
    }
    return {
        "miou": round(100.0 * s["miou"], 3),
        "accuracy": round(100.0 * s["accuracy"], 3),
        "iou": iou,
        "points": s["points"],
    }
