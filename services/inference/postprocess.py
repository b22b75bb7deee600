"""From the network's logits to what the Segmentation message carries (pure: numpy only).

Per pixel: the class with the highest logit and its softmax probability (float16); 0 / 0.0 where the
sensor had no return. Per valid point: its vehicle-frame xyz (from the Frame's un-normalised xyz_m) with
the same label and confidence, so points and label image always agree (SemanticKITTI scores points).

The ignore class (0, "unlabeled") is never trained (DESIGN.md section 5), so its logit carries no
meaning; by default a valid return can not be labelled 0, which would make safety ignore the point.

`BatchRunner` stacks the paired inputs, runs the model and postprocesses each sensor; an exception in
any of that becomes a `BatchOutcome` with `error` set, so the service publishes the batch as invalid and
goes on with the next one.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from services.common.classes import IGNORE_ID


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
    scores = logits if predict_ignore else logits[IGNORE_ID + 1 :]
    labels = np.argmax(scores, axis=0).astype(np.uint8)
    if not predict_ignore:
        labels += IGNORE_ID + 1
    top = np.max(scores, axis=0)
    # p(top) = 1 / sum_k exp(l_k - l_top): one exp pass, no division per class.
    shifted = np.subtract(scores, top, dtype=np.float32)
    np.exp(shifted, out=shifted)
    confidence = np.reciprocal(shifted.sum(axis=0))
    return labels, confidence.astype(np.float16)


def postprocess(
    logits: np.ndarray, valid_mask: np.ndarray, xyz_m: np.ndarray, predict_ignore: bool = False
) -> SensorResult:
    """One sensor's result from its logits K x H x W, valid mask H x W and xyz 3 x H x W."""
    k, h, w = logits.shape
    if valid_mask.shape != (h, w) or xyz_m.shape != (3, h, w):
        raise ValueError(
            f"logits {logits.shape}, valid_mask {valid_mask.shape} and xyz_m {xyz_m.shape} do not agree"
        )
    labels, confidence = classify(logits, predict_ignore)
    valid = valid_mask.astype(bool, copy=False)
    labels[~valid] = IGNORE_ID
    confidence[~valid] = 0.0
    return SensorResult(
        labels=labels,
        confidence=confidence,
        points_xyz_m=np.ascontiguousarray(xyz_m[:, valid].T, dtype=np.float32),
        point_labels=labels[valid],
        point_confidence=confidence[valid],
    )


@dataclass(frozen=True)
class BatchOutcome:
    results: tuple[SensorResult, ...]  # one per input, in order; empty when error is set
    error: str | None  # one line: why this batch failed
    inference_ms: float  # the model call alone
    total_ms: float  # stacking + model + postprocess

    @property
    def ok(self) -> bool:
        return self.error is None


class BatchRunner:
    """Runs one batch through `run` (B x C x H x W float32 -> B x K x H x W logits) and postprocesses it."""

    def __init__(self, run: Callable[[np.ndarray], np.ndarray], predict_ignore: bool = False) -> None:
        self._run = run
        self._predict_ignore = predict_ignore
        self._buffers: dict[tuple[int, ...], np.ndarray] = {}

    def __call__(
        self, inputs: Sequence[np.ndarray], masks: Sequence[np.ndarray], xyzs: Sequence[np.ndarray]
    ) -> BatchOutcome:
        t0 = time.perf_counter_ns()
        t_model = 0
        try:
            batch = self._stack(inputs)
            t1 = time.perf_counter_ns()
            logits = self._run(batch)
            t_model = time.perf_counter_ns() - t1
            if logits.shape[0] != len(inputs):
                raise ValueError(f"model returned {logits.shape[0]} results for a batch of {len(inputs)}")
            results = tuple(
                postprocess(logits[i], masks[i], xyzs[i], self._predict_ignore) for i in range(len(inputs))
            )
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
