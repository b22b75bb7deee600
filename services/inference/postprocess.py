"""From the network's output to what the Segmentation message carries (pure: numpy only).

Per pixel: the class with the highest logit and its softmax probability (float16); 0 / 0.0 where the
sensor had no return. Per valid point: its vehicle-frame xyz (from the Frame's un-normalised xyz_m) with
the same label and confidence, so points and label image always agree (SemanticKITTI scores points).

The argmax and confidence are normally computed inside the ONNX graph (runtime.py appends them, so the
21 MB logits of a batch never leave the session); `classify` is the numpy reference of that step and the
path for a model run without it. The ignore class (0, "unlabeled") is never trained (docs/design.md,
Classes), so its logit carries no meaning: by default a valid return cannot be labelled 0, which would make
safety ignore the point.

`BatchRunner` stacks the paired inputs, runs the model and finishes each sensor; an exception in any of
that becomes a `BatchOutcome` with `error` set, so the service publishes the batch as invalid and goes
on with the next one.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from forksense.contracts.classes import IGNORE_ID

# A model call: float32 B x C x H x W -> (labels uint8 B x H x W, confidence float16 B x H x W)
RunFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class SensorResult:
    labels: np.ndarray  # uint8 H x W
    confidence: np.ndarray  # float16 H x W
    points_xyz_m: np.ndarray  # float32 N x 3
    point_labels: np.ndarray  # uint8 N
    point_confidence: np.ndarray  # float16 N


def classify(logits: np.ndarray, predict_ignore: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Argmax and softmax probability of the chosen class for logits K x H x W (float32)."""
    if logits.ndim != 3:
        raise ValueError(f"logits must be K x H x W, got shape {logits.shape}")
    first = 0 if predict_ignore else IGNORE_ID + 1
    scores = logits[first:]
    labels = np.argmax(scores, axis=0).astype(np.uint8)
    labels += first
    top = np.max(scores, axis=0)
    # p(top) = 1 / sum_k exp(l_k - l_top): one exp pass, no division per class.
    shifted = np.subtract(scores, top, dtype=np.float32)
    np.exp(shifted, out=shifted)
    confidence = np.reciprocal(shifted.sum(axis=0))
    return labels, confidence.astype(np.float16)


def classify_batch(logits: np.ndarray, predict_ignore: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """`classify` over B x K x H x W logits: (labels B x H x W, confidence B x H x W)."""
    pairs = [classify(x, predict_ignore) for x in logits]
    return np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])


def finish(
    labels: np.ndarray, confidence: np.ndarray, valid_mask: np.ndarray, xyz_m: np.ndarray
) -> SensorResult:
    """One sensor's result: zero where no return, and the labelled valid points (copies, not views)."""
    h, w = labels.shape
    if confidence.shape != (h, w) or valid_mask.shape != (h, w) or xyz_m.shape != (3, h, w):
        raise ValueError(
            f"labels {labels.shape}, confidence {confidence.shape}, valid_mask {valid_mask.shape} and "
            f"xyz_m {xyz_m.shape} do not agree"
        )
    # 0/1 whatever the producer sent: a mask value of 2 would double the labels (person 3 -> other_ground
    # 6, a narrower field in safety) and scramble the float16 confidence bits
    valid = np.not_equal(valid_mask, 0).view(np.uint8)
    labels = labels * valid  # integer products: much faster than boolean-mask assignment
    confidence = (confidence.view(np.uint16) * valid.astype(np.uint16)).view(np.float16)
    index = np.flatnonzero(valid)
    points = np.empty((index.size, 3), np.float32)
    flat = xyz_m.reshape(3, -1)
    for c in range(3):
        np.take(flat[c], index, out=points[:, c])
    return SensorResult(
        labels=labels,
        confidence=confidence,
        points_xyz_m=points,
        point_labels=labels.reshape(-1)[index],
        point_confidence=confidence.reshape(-1)[index],
    )


def postprocess(
    logits: np.ndarray, valid_mask: np.ndarray, xyz_m: np.ndarray, predict_ignore: bool = False
) -> SensorResult:
    """One sensor's result from its logits K x H x W (the numpy path)."""
    labels, confidence = classify(logits, predict_ignore)
    return finish(labels, confidence, valid_mask, xyz_m)


@dataclass(frozen=True)
class BatchOutcome:
    results: tuple[SensorResult, ...]  # one per input, in order; empty when error is set
    error: str | None  # one line: why this batch failed
    inference_ms: float  # the model call alone
    total_ms: float  # stacking + model + finishing

    @property
    def ok(self) -> bool:
        return self.error is None


def _same_shape_groups(inputs: Sequence[np.ndarray]) -> list[list[int]]:
    """Indices of the inputs grouped by image shape, in order of first appearance (one group: a batch)."""
    groups: dict[tuple[int, ...], list[int]] = {}
    for i, x in enumerate(inputs):
        groups.setdefault(tuple(x.shape), []).append(i)
    return list(groups.values())


class BatchRunner:
    """Runs one batch through `run` and finishes each sensor's result."""

    def __init__(self, run: RunFn) -> None:
        self._run = run
        self._buffers: dict[tuple[int, ...], np.ndarray] = {}

    def __call__(
        self, inputs: Sequence[np.ndarray], masks: Sequence[np.ndarray], xyzs: Sequence[np.ndarray]
    ) -> BatchOutcome:
        t0 = time.perf_counter_ns()
        t_model = 0
        try:
            results_by_index: dict[int, SensorResult] = {}
            for group in _same_shape_groups(inputs):  # sensors in different modes: one call per width
                batch = self._stack([inputs[i] for i in group])
                t1 = time.perf_counter_ns()
                labels, confidence = self._run(batch)
                t_model += time.perf_counter_ns() - t1
                if len(labels) != len(group) or len(confidence) != len(group):
                    raise ValueError(f"model returned {len(labels)} results for a batch of {len(group)}")
                for k, i in enumerate(group):
                    results_by_index[i] = finish(labels[k], confidence[k], masks[i], xyzs[i])
            results = tuple(results_by_index[i] for i in range(len(inputs)))
            error = None
        except Exception as exc:  # any failure of this batch: report it, keep the service alive
            results, error = (), f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        return BatchOutcome(results, error, t_model / 1e6, (time.perf_counter_ns() - t0) / 1e6)

    def _stack(self, inputs: Sequence[np.ndarray]) -> np.ndarray:
        # A reused buffer: the 2 x 8 x 128 x 2048 batch is 16 MB, not worth allocating at 10 Hz.
        shape = (len(inputs), *inputs[0].shape)
        buf = self._buffers.get(shape)
        if buf is None:
            buf = self._buffers[shape] = np.empty(shape, np.float32)
        for i, x in enumerate(inputs):
            buf[i] = x  # raises on a shape mismatch, which fails this batch only
        return buf
