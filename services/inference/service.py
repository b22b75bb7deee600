"""The inference service: both sensors' Frames in, one batch through the model, a Segmentation per sensor out.

Streams in: `fk/{vehicle}/lidar/{sensor}/frame` for each configured sensor (10 Hz, ring channel, latest
wins). Streams out: `fk/{vehicle}/perception/{sensor}/segmentation` (10 Hz). Glue only: pairing, the
model session and postprocessing are the pure modules beside this one.

Every frame that does not reach the model is counted (Health counters): `skip_invalid:<sensor>`
(header.valid false), `skip_spec_mismatch:<sensor>` (packed for another InputSpec than the model's
card), `skip_malformed:<sensor>` (arrays of the wrong dtype/shape), and the pairer's `pair:skip_*`.
A batch that fails in the model is published as invalid Segmentations (`batch_errors`); the loop goes on.
Run: `python -m services.inference.service --config deploy/config/inference.yaml`.
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass

import numpy as np

from forksense.config import ConfigError
from forksense.contracts.codec import PayloadError, Split, from_tensor, split
from forksense.contracts.messages import Frame, Header, Segmentation
from node.runtime import Publisher, Service, derive_header, now_ns, run_service, stamp
from services.inference.config import InferenceConfig
from services.inference.counters import COUNTERS
from services.inference.pairing import Batch, Pairer
from services.inference.postprocess import BatchOutcome, BatchRunner, SensorResult
from services.inference.runtime import InferenceRuntime, ModelError

log = logging.getLogger("forksense.inference")


@dataclass(frozen=True)
class FrameInput:
    header: Header
    input: np.ndarray  # float32 C x H x W
    valid_mask: np.ndarray  # uint8 H x W
    xyz_m: np.ndarray  # float32 3 x H x W


def unpack(frame: Frame, shape: tuple[int, int, int], widths: tuple[int, ...] | None = None) -> FrameInput:
    """The Frame's arrays as C x H x W views; any of `widths` (default: the shape's W only)."""
    c, h, w = shape
    if widths is not None:
        got = tuple(int(d) for d in frame.input.shape)
        if len(got) == 3 and got[2] in widths:
            w = got[2]  # the other arrays must then have this width too (checked below)
    return FrameInput(
        header=frame.header,
        input=from_tensor(frame.input, np.float32, (c, h, w)),
        valid_mask=from_tensor(frame.valid_mask, np.uint8, (h, w)),
        xyz_m=from_tensor(frame.xyz_m, np.float32, (3, h, w)),
    )


def segmentation(
    item: FrameInput,
    sensor: str,
    result: SensorResult | None,
    outcome: BatchOutcome,
    start_ns: int,
    batch: Batch,
    model_sha256: str,
) -> Segmentation | Split:
    """One sensor's message; without a result it is an invalid message that still says why and when."""
    msg = Segmentation(
        header=derive_header(item.header, frame_id="vehicle", valid=result is not None),
        sensor=sensor,
        inference_ms=outcome.inference_ms,
        batch_size=len(batch.frames),
        queue_age_ms=(start_ns - item.header.stamp_ns) / 1e6,
        partial_batch=batch.partial,
        model_sha256=model_sha256,
    )
    if result is None:
        return msg
    arrays = {
        "labels": result.labels,
        "confidence": result.confidence,
        "points_xyz_m": result.points_xyz_m,
        "point_labels": result.point_labels,
        "point_confidence": result.point_confidence,
    }
    return split(msg, arrays)


class Inference:
    """The loop's state: subscribers, pairer, model, publishers."""

    def __init__(self, svc: Service, cfg: InferenceConfig) -> None:
        try:
            self.model = InferenceRuntime(cfg.runtime, cfg.input)
        except ModelError as exc:
            raise ConfigError(str(exc)) from None  # one line, exit code 2
        self.svc, self.cfg = svc, cfg
        self.spec_sha = self.model.info.card.input.sha256()
        self.runner = BatchRunner(self.model.run)
        self.pairer: Pairer[FrameInput] = Pairer(cfg.pairing)
        self.subs = {s: svc.subscriber("frame", sensor=s) for s in cfg.sensors}
        self.pubs: dict[str, Publisher] = {s: svc.publisher("segmentation", sensor=s) for s in cfg.sensors}
        svc.status = f"model {self.model.info.path.name} on {self.model.info.providers[0]}"

    def drain(self) -> int:
        """Hand every waiting frame to the pairer; returns how many arrived."""
        n = 0
        for sensor, sub in self.subs.items():
            while (frame := sub.poll()) is not None:
                n += 1
                item = self.accept(sensor, frame)
                if item is not None:
                    self.pairer.offer(sensor, frame.header.stamp_ns, time.monotonic_ns(), item)
        return n

    def accept(self, sensor: str, frame: Frame) -> FrameInput | None:
        reason = None
        if not frame.header.valid:
            reason = "skip_invalid"
        elif frame.input_spec_sha256 != self.spec_sha:
            reason = "skip_spec_mismatch"
            self.svc.ratelog.warning(
                reason, f"{sensor}: frame packed for another input spec than the model's"
            )
        else:
            try:
                return unpack(frame, self.model.input_shape, self.model.widths)
            except PayloadError as exc:
                reason = "skip_malformed"
                self.svc.ratelog.warning(reason, f"{sensor}: malformed frame: {exc}")
        self.svc.count(f"{reason}:{sensor}")
        return None

    def process(self, batch: Batch[FrameInput]) -> None:
        items = [p.item for p in batch.frames]
        with self.svc.stage("inference") as st:
            outcome = self.runner(
                [i.input for i in items], [i.valid_mask for i in items], [i.xyz_m for i in items]
            )
        if not outcome.ok:
            self.svc.count("batch_errors")
            self.svc.ratelog.warning(
                "batch", f"batch of {len(items)} failed, published invalid: {outcome.error}"
            )
        results = outcome.results or (None,) * len(items)
        for p, result in zip(batch.frames, results, strict=True):
            msg = segmentation(p.item, p.sensor, result, outcome, st.start_ns, batch, self.model.info.sha256)
            stamp(msg.header, "inference", st.start_ns, now_ns())
            self.pubs[p.sensor].put(msg)

    def loop(self) -> None:
        idle_s = self.cfg.idle_poll_ms / 1000
        while self.svc.running:
            arrived = self.drain()
            for key, value in self.pairer.counters.items():
                self.svc.counters[f"pair:{key}"] = value
            batch = self.pairer.poll(time.monotonic_ns())
            if batch is not None:
                self.process(batch)
            elif not arrived:
                self.svc.wait(idle_s)


def body(svc: Service, cfg: InferenceConfig) -> None:
    Inference(svc, cfg).loop()


CONFIG_MODEL = InferenceConfig


def main(argv: list[str] | None = None) -> int:
    return run_service("inference", InferenceConfig, body, argv, counters=COUNTERS)


if __name__ == "__main__":
    sys.exit(main())
