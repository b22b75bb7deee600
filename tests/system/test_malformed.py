"""Malformed traffic on every stream of the table while the pipeline runs: garbage bytes, a valid protobuf
of the wrong type, Tensors whose bytes do not match their shape, NaN values. No process may crash
(restarts == 0), the rejects must be counted in Health, and the SafetyCommand must keep flowing at 50 Hz.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
import zenoh
from conftest import INTRUDER, running_graph

from forksense.contracts import topics
from forksense.contracts.codec import to_tensor
from forksense.contracts.messages import (
    Frame,
    GroundTruth,
    Health,
    LidarScan,
    SafetyCommand,
    Segmentation,
    Tensor,
    VehicleState,
)
from forksense.contracts.modelcard import ModelCard, card_path

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SENSOR = "front"
H, W = 128, 2048
REPEAT = 8  # messages of each kind and stream
GAP_S = 0.05
# Latest-wins ring channels keep only the newest message: inference polls frames only between batches
# (seconds apart on the CPU), so frames are sent slower for some of them to reach it at all.
SLOW_CONSUMER_GAP_S = {"frame": 0.25}
CONSUMERS = {  # stream -> the service prefix whose own reject counters count what it could not use
    "scan": "preprocess_front:",
    "frame": "inference:",
    "segmentation": "safety:",
    "health": "safety:",
}


def _header(msg) -> None:
    msg.header.stamp_ns = msg.header.publish_ns = time.time_ns()
    msg.header.valid = True
    msg.header.source = INTRUDER


def _short(dtype, shape: tuple[int, ...]) -> Tensor:
    """A Tensor that claims shape x dtype but holds 3 bytes."""
    t = to_tensor(np.zeros((1,) * len(shape), dtype))
    t.shape[:] = list(shape)
    t.data = b"\x01\x02\x03"
    return t


def _f32(a: np.ndarray) -> Tensor:
    return to_tensor(a.astype(np.float32))


def wrong_size(stream: str, spec_sha: str):
    """A message of the stream's own type whose Tensors do not hold shape x itemsize bytes."""
    u8, u32, f32 = np.uint8, np.uint32, np.float32
    msgs = {
        "scan": lambda: LidarScan(
            sensor=SENSOR, range_mm=_short(u32, (H, W)), reflectivity=_short(u8, (H, W))
        ),
        "frame": lambda: Frame(
            sensor=SENSOR,
            input=_short(f32, (8, H, W)),
            valid_mask=_short(u8, (H, W)),
            input_spec_sha256=spec_sha,
        ),
        "segmentation": lambda: Segmentation(
            sensor=SENSOR, points_xyz_m=_short(f32, (10, 3)), point_labels=_short(u8, (10,))
        ),
        "sim_truth": lambda: GroundTruth(sensor=SENSOR, labels=_short(u8, (H, W))),
    }
    return msgs.get(stream, lambda: None)()


def with_nan(stream: str, spec_sha: str):
    """Well-formed Tensors full of NaN (ranges, coordinates, speeds); a frame packed for the model's spec,
    so that inference really runs on it."""
    nan = float("nan")
    msgs = {
        "scan": lambda: LidarScan(sensor=SENSOR, xyz_m=_f32(np.full((H, W, 3), nan)), destaggered=True),
        "frame": lambda: Frame(
            sensor=SENSOR,
            input=_f32(np.full((8, H, W), nan)),
            xyz_m=_f32(np.full((3, H, W), nan)),
            valid_mask=to_tensor(np.ones((H, W), np.uint8)),
            input_spec_sha256=spec_sha,
        ),
        "segmentation": lambda: Segmentation(
            sensor=SENSOR,
            points_xyz_m=_f32(np.full((50, 3), nan)),
            point_labels=to_tensor(np.full(50, 3, np.uint8)),  # persons, at NaN positions
            point_confidence=to_tensor(np.full(50, nan, np.float16)),
        ),
        "safety_command": lambda: SafetyCommand(speed_cap_mps=nan, nearest_obstacle_m=nan),
        "vehicle_state": lambda: VehicleState(speed_mps=nan, steering_angle_rad=nan),
        "sim_pose": lambda: VehicleState(speed_mps=nan, x_m=nan, y_m=nan, yaw_rad=nan),
    }
    return msgs.get(stream, lambda: None)()


def wrong_type(stream: str):
    """A valid protobuf of another message type (with a fresh, valid header)."""
    return Segmentation(sensor=SENSOR) if stream == "health" else Health(service=INTRUDER)


def payloads(stream: str, spec_sha: str) -> list[tuple[str, bytes]]:
    """(kind, payload) pairs; spec_sha: the model's InputSpec, so that bad frames get past the spec check."""
    kinds = [("garbage", b"\xff\x00garbage\x13\x37" * 7), ("truncated", b"\x0a\x05\x08")]
    for kind, make in (("wrong_type", wrong_type), ("wrong_size", wrong_size), ("nan", with_nan)):
        msg = make(stream) if make is wrong_type else make(stream, spec_sha)
        if msg is not None:
            _header(msg)
            kinds.append((kind, msg.SerializeToString()))
    return kinds


def key_of(stream: topics.Stream) -> str:
    fields = {"sensor": SENSOR, "service": INTRUDER}
    return stream.format(vehicle="fk1", **{f: fields[f] for f in stream.fields if f != "vehicle"})


def input_errors(health: dict[str, Health], stream: topics.Stream) -> int:
    return sum(
        i.errors
        for name, h in health.items()
        if name != "launcher"
        for i in h.inputs
        if stream.pattern().match(i.key.replace("*", SENSOR))
    )


def reject_counters(health: dict[str, Health]) -> dict[str, int]:
    # rejects only: ring-channel drops and superseded/skipped scans are normal operation on a busy box
    words = ("malformed", "bad", "invalid", "reject", "error", "unknown", "skip_spec")
    return {
        f"{name}:{k}": v
        for name, h in health.items()
        if name != "launcher"
        for k, v in h.counters.items()
        if any(w in k for w in words)
    }


def _wait_running(live, trace) -> None:
    ok = live.wait_for(
        lambda: (
            len(trace.commands) > 100 and {"inference", "safety", "recorder"} <= set(live.monitor.obs.health)
        ),
        150,
        poll_s=0.2,
    )
    assert ok, f"graph did not come up: health from {sorted(live.monitor.obs.health)}"
    # until inference publishes, the segmentation stream has no producer yet: wait for its first result
    assert live.wait_for(lambda: any(c[3] > 0 and c[2] & 1 == 0 for c in trace.commands), 150, poll_s=0.2)


def test_malformed_traffic_on_every_stream_is_counted_and_crashes_nothing(tmp_path, demo_model):
    with running_graph(tmp_path / "run", demo_model) as (live, trace):
        _wait_running(live, trace)
        obs = live.monitor.obs
        errors_before = {s.name: input_errors(obs.health, s) for s in topics.STREAMS}
        counters_before = reject_counters(obs.health)
        session = live.svc.session
        spec_sha = ModelCard.load(card_path(demo_model)).input.sha256()
        t0 = time.time_ns()
        sent = 0
        for stream in topics.STREAMS:
            pub = session.declare_publisher(key_of(stream), congestion_control=zenoh.CongestionControl.DROP)
            for _kind, payload in payloads(stream.name, spec_sha):
                for _ in range(REPEAT):
                    pub.put(payload)
                    sent += 1
                    time.sleep(SLOW_CONSUMER_GAP_S.get(stream.name, GAP_S))
            pub.undeclare()
        t1 = time.time_ns()
        time.sleep(3.0)  # two Health periods
        errors_after = {s.name: input_errors(obs.health, s) for s in topics.STREAMS}
        counters_after = reject_counters(obs.health)
        processes = {st.spec.name: (st.restarts, list(st.exit_codes)) for st in live.sup.states}
        cmds = [c for c in trace.since(t0) if c[0] <= t1]

    new_errors = {k: errors_after[k] - errors_before[k] for k in errors_after}
    new_counters = {
        k: v - counters_before.get(k, 0) for k, v in counters_after.items() if v > counters_before.get(k, 0)
    }
    print(f"sent {sent} malformed messages in {(t1 - t0) / 1e9:.1f} s")
    print(f"decode errors counted per stream: {new_errors}")
    print(f"reject counters that went up: {new_counters}")
    assert all(r == 0 and not codes for r, codes in processes.values()), processes

    def counted(stream: str) -> int:
        prefix = CONSUMERS.get(stream, "recorder:")
        return new_errors[stream] + sum(v for k, v in new_counters.items() if k.startswith(prefix))

    missing = [s.name for s in topics.STREAMS if counted(s.name) <= 0]
    assert not missing, f"no Health counted the malformed messages on {missing}"
    for consumer in ("preprocess_front:", "inference:", "safety:"):  # the tensor checks of each stage
        assert any(k.startswith(consumer) for k in new_counters), (consumer, new_counters)
    stamps = np.asarray([c[0] for c in cmds], dtype=np.int64)
    rate_hz = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9)
    max_gap_ms = float(np.diff(stamps).max() / 1e6)
    print(f"SafetyCommand during the injection: {rate_hz:.1f} Hz, largest gap {max_gap_ms:.0f} ms")
    assert rate_hz > 40, rate_hz
    assert max_gap_ms < 500, max_gap_ms
