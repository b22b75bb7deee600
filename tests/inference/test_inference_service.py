"""The inference service as a real process on loopback: two Frame streams in, two Segmentation streams out."""

from __future__ import annotations

import time

import numpy as np
import pytest
from helpers import latest_health, open_test_session, start_with_config, stop, zenoh_section

from forksense.contracts.codec import decode, from_tensor, to_tensor
from forksense.contracts.messages import Frame, Header, Segmentation
from forksense.contracts.modelcard import file_sha256
from node.runtime import now_ns

SENSORS = ("front", "rear_down")


def make_frame(sensor, stamp_ns, spec, valid=True, spec_sha=None, seed=0):
    rng = np.random.default_rng(seed)
    h, w = spec.height, spec.width
    mask = (rng.random((h, w)) > 0.25).astype(np.uint8)
    f = Frame(header=Header(stamp_ns=stamp_ns, valid=valid, frame_id="vehicle"), sensor=sensor)
    to_tensor(rng.normal(size=(len(spec.channels), h, w)).astype(np.float32), f.input)
    to_tensor(mask, f.valid_mask)
    to_tensor(rng.normal(0, 5, (3, h, w)).astype(np.float32), f.xyz_m)
    f.input_spec_sha256 = spec.sha256() if spec_sha is None else spec_sha
    return f


def start_service(tmp_path, model, spec, port, via_cli=True):
    cfg = {
        "zenoh": zenoh_section(listen=[port]),
        "health_period_ms": 200,
        "pairing": {"sensors": list(SENSORS), "deadline_ms": 40},
        "runtime": {
            "model_path": str(model),
            "providers": ["CPUExecutionProvider"],
            "warmup_runs": 1,
            "tuning": {"intra_op_threads": 1},
        },
        "input": spec.model_dump(mode="json"),
    }
    entry = ["services.cli", "inference"] if via_cli else ["services.inference.service"]
    return start_with_config(entry, cfg, tmp_path / "inference.yaml")


@pytest.mark.integration
def test_two_frame_streams_in_two_segmentations_out(tmp_path, tiny_model, tiny_spec, free_port):
    import zenoh

    port = free_port
    proc = start_service(tmp_path, tiny_model, tiny_spec, port)
    session = open_test_session(connect=[port])
    try:
        pubs = {s: session.declare_publisher(f"fk/fk1/lidar/{s}/frame") for s in SENSORS}
        subs = {
            s: session.declare_subscriber(
                f"fk/fk1/perception/{s}/segmentation", zenoh.handlers.FifoChannel(64)
            )
            for s in SENSORS
        }
        health = session.declare_subscriber("fk/fk1/health/inference", zenoh.handlers.RingChannel(1))
        got: dict[str, list[Segmentation]] = {s: [] for s in SENSORS}
        deadline = time.monotonic() + 30
        k = 0
        while time.monotonic() < deadline and min(len(v) for v in got.values()) < 3:
            assert proc.poll() is None, proc.stderr.read()
            k += 1
            stamp = now_ns()
            # the ring channel (depth 2) keeps only the latest: give the service time to see each
            pubs["front"].put(make_frame("front", stamp, tiny_spec, valid=False).SerializeToString())
            time.sleep(0.02)
            pubs["front"].put(
                make_frame("front", stamp + 1, tiny_spec, spec_sha="0" * 64).SerializeToString()
            )
            time.sleep(0.02)
            for s in SENSORS:
                pubs[s].put(make_frame(s, stamp + 2 * 10**6, tiny_spec, seed=k).SerializeToString())
            time.sleep(0.1)
            for s in SENSORS:
                while (sample := subs[s].try_recv()) is not None:
                    got[s].append(decode(Segmentation, sample.payload.to_bytes()))
        assert min(len(v) for v in got.values()) >= 3, "no segmentations received"
        sha = file_sha256(tiny_model)
        for s in SENSORS:
            for msg in got[s]:
                check_segmentation(msg, s, tiny_spec, sha)
        assert any(m.batch_size == 2 and not m.partial_batch for m in got["front"] + got["rear_down"])
        time.sleep(0.5)  # Health comes every 200 ms: let one carry the last counts
        counters = latest_health(health).counters
        # the first rounds may go out before the service subscribed: at least one of each, at most k
        assert 1 <= counters["skip_invalid:front"] <= k and 1 <= counters["skip_spec_mismatch:front"] <= k
        assert "skip_invalid:rear_down" not in counters
    finally:
        session.close()
        rc, _, err = stop(proc)
    assert rc == 0, err
    assert "runs on CPUExecutionProvider" in err


def check_segmentation(msg, sensor, spec, sha):
    assert msg.sensor == sensor and msg.header.valid and msg.model_sha256 == sha
    assert msg.header.stages[-1].stage == "inference"
    assert msg.header.stages[-1].end_ns >= msg.header.stages[-1].start_ns > 0
    labels = from_tensor(msg.labels, np.uint8, (spec.height, spec.width))
    points = from_tensor(msg.points_xyz_m, np.float32, (None, 3))
    assert points.shape[0] == from_tensor(msg.point_labels, np.uint8).shape[0] == np.count_nonzero(labels)
    assert msg.inference_ms > 0 and msg.queue_age_ms >= 0


@pytest.mark.integration
def test_card_mismatch_stops_the_service_with_one_line(tmp_path, tiny_model, tiny_spec, free_port):
    other = tiny_spec.model_copy(update={"width": tiny_spec.width * 2})
    proc = start_service(tmp_path, tiny_model, other, free_port, via_cli=False)
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 2
    lines = [line for line in err.splitlines() if "card does not match the preprocessing" in line]
    assert len(lines) == 1 and "width: model card has 64, preprocessing has 128" in lines[0]
    assert "Traceback" not in err


def test_failed_batch_gives_invalid_messages_that_keep_the_stamps(tiny_spec):
    from services.inference.pairing import Batch, Pending
    from services.inference.postprocess import BatchRunner
    from services.inference.service import segmentation, unpack

    frame = make_frame("front", 123_000_000, tiny_spec)
    frame.header.stages.add(stage="preprocess", start_ns=1, end_ns=2)
    item = unpack(frame, (8, tiny_spec.height, tiny_spec.width))

    def broken(batch):
        raise RuntimeError("out of memory")

    outcome = BatchRunner(broken)([item.input], [item.valid_mask], [item.xyz_m])
    batch = Batch((Pending("front", 123_000_000, 0, item),), ("rear_down",), "deadline")
    msg = segmentation(item, "front", None, outcome, 124_000_000, batch, "ab" * 32)
    assert not msg.header.valid and msg.header.stamp_ns == 123_000_000
    assert [s.stage for s in msg.header.stages] == ["preprocess"]
    assert msg.partial_batch and msg.batch_size == 1 and msg.queue_age_ms == pytest.approx(1.0)
    assert len(msg.labels.data) == 0 and len(msg.points_xyz_m.data) == 0


def test_invalid_parent_frame_stays_invalid(tiny_spec):
    from services.inference.pairing import Batch, Pending
    from services.inference.postprocess import BatchRunner, classify_batch
    from services.inference.service import segmentation, unpack

    frame = make_frame("front", 5, tiny_spec)
    item = unpack(frame, (8, tiny_spec.height, tiny_spec.width))
    k = 10
    zeros = np.zeros((1, k, tiny_spec.height, tiny_spec.width), np.float32)
    outcome = BatchRunner(lambda b: classify_batch(zeros))([item.input], [item.valid_mask], [item.xyz_m])
    batch = Batch((Pending("front", 5, 0, item),), (), "paired")
    ok = segmentation(item, "front", outcome.results[0], outcome, 6, batch, "")
    assert ok.header.valid
    frame.header.valid = False  # derive_header ANDs the parent's flag
    assert not segmentation(item, "front", outcome.results[0], outcome, 6, batch, "").header.valid
