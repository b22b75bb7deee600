"""The CAN glue of the safety and vehicle services, without a network: receivers count every rejected
frame (bad CRC, repeated counter, unknown id, wrong length, out-of-range signal); the cyclic sender never
repeats an old decision."""

import time

import can
import pytest
from can.interfaces.virtual import VirtualBus

from forksense.can import allowlist, dbc, e2e
from node.can.log import FrameLog
from node.runtime import Service, now_ns
from services.safety import policy
from services.safety.config import SafetyLimits
from services.safety.service import (
    CyclicCommand,
    SafetyProcessSettings,
    SafetySettings,
    VehicleStateReceiver,
    load_limits,
    start_cyclic,
)
from services.vehicle import dynamics as D
from services.vehicle.service import CommandReceiver, VehicleSimSettings

DB = dbc.load_database()
CODEC = dbc.CanCodec(DB)


def vehicle_frame(counter: int, speed: float = 1.0) -> can.Message:
    data = CODEC.encode_vehicle(dbc.VehicleFrame(speed, 0.1, dbc.Direction.FORWARD, counter))
    return can.Message(arbitration_id=0x200, is_extended_id=False, data=data)


def raw(can_id: int, data: bytes, extended: bool = False) -> can.Message:
    return can.Message(arbitration_id=can_id, is_extended_id=extended, data=data)


@pytest.fixture
def safety_rx():
    svc = Service("safety", SafetySettings())  # not opened: counters only, no network
    return svc, VehicleStateReceiver(CODEC, svc, FrameLog(None))


def test_vehicle_state_receiver_accepts_and_counts_rejections(safety_rx):
    svc, rx = safety_rx
    rx.on_message_received(vehicle_frame(0))
    rx.on_message_received(vehicle_frame(1))
    assert rx.latest is None  # the E2E sync phase: three in sequence before the first is used
    rx.on_message_received(vehicle_frame(2))
    assert rx.latest is not None and rx.latest.speed_mps == pytest.approx(1.0)
    assert rx.latest.direction is dbc.Direction.FORWARD and rx.latest.valid
    bad = bytearray(vehicle_frame(3).data)
    bad[3] ^= 0x40
    rx.on_message_received(raw(0x200, bytes(bad)))
    rx.on_message_received(vehicle_frame(2))  # repeated counter
    rx.on_message_received(raw(0x123, bytes(8)))  # unknown id
    rx.on_message_received(raw(0x200, bytes(8), extended=True))  # right number, wrong id type
    rx.on_message_received(raw(0x200, bytes(vehicle_frame(1).data[:6])))  # wrong length
    rx.on_message_received(raw(0x100, bytes(8)))  # our own command id: not something we receive
    over = bytearray(8)
    over[1] = (1 << 4) | 3  # direction FORWARD, counter 3
    over[2:4] = (6000).to_bytes(2, "little")  # 6 m/s, above the DBC's 5 m/s
    rx.on_message_received(raw(0x200, e2e.protect(CODEC.data_id(CODEC.vehicle), bytes(over))))
    assert svc.counters == {
        "can_rx_initial": 1,
        "can_rx_sync": 1,
        "can_rx_wrong_crc": 1,
        "can_rx_repeated": 1,
        "can_rx_unknown_id": 4,
        "can_rx_out_of_range": 1,
    }
    assert rx.latest.speed_mps == pytest.approx(1.0)  # nothing rejected reached the policy


def test_command_receiver_link_and_rejections():
    svc = Service("vehicle", VehicleSimSettings(route={"waypoints_m": [[0, 0], [1, 0]]}))
    rx = CommandReceiver(CODEC, svc, FrameLog(None), cycle_ms=20.0)
    ok, frame, since = rx.link(now_ns())
    assert not ok and frame is None and since == float("inf")
    for counter in (1, 2, 3):  # the E2E sync phase: three in sequence
        good = dbc.SafetyFrame(
            dbc.SafetyState.SLOW, 0.5, 2.0, 4, None, dbc.Reason.OBSTACLE_SLOW, 100.0, counter
        )
        rx.on_message_received(raw(0x100, CODEC.encode_safety(good)))
    ok, frame, _ = rx.link(now_ns())
    assert ok and frame.state is dbc.SafetyState.SLOW and frame.speed_cap_mps == pytest.approx(0.5)
    bad = bytearray(CODEC.encode_safety(good))
    bad[1] = (bad[1] & 0x8F) | (7 << 4)  # state 7 with a valid CRC and next counter
    bad = e2e.protect(CODEC.data_id(CODEC.safety), e2e.with_counter(bytes(bad), 4))
    rx.on_message_received(raw(0x100, bad))
    rx.on_message_received(raw(0x7FF, bytes(8)))
    assert svc.counters == {
        "can_rx_initial": 1,
        "can_rx_sync": 1,
        "can_rx_out_of_range": 1,
        "can_rx_unknown_id": 1,
    }
    # the vehicle acts one control cycle before the DBC's 100 ms so its reaction stays within 100 ms
    last = rx.e2e.last_ok_ns
    assert rx.link(last + 80_000_000)[0] and not rx.link(last + 80_000_001)[0]


def test_cyclic_sender_counts_up_and_goes_stop_deadline_miss_when_decisions_stop():
    allow = allowlist.send_allowlist(DB, dbc.SAFETY_NODE)
    sender = CyclicCommand(CODEC, FrameLog(None), 60.0, allow)
    msg = sender.frame()
    sender(msg)
    first = CODEC.decode_safety(bytes(msg.data))
    assert first.state is dbc.SafetyState.STOP and first.reason & dbc.Reason.NO_INPUT  # before any input
    sender.update(policy.Decision(dbc.SafetyState.DRIVE, 2.0, dbc.Reason(0), perception_age_ms=120.0))
    sender(msg)
    out = CODEC.decode_safety(bytes(msg.data))
    assert (out.state, out.counter, out.perception_age_ms) == (dbc.SafetyState.DRIVE, 2, 200.0)  # ceil
    sender._decided_ns = time.monotonic_ns() - 61_000_000  # the decision loop stalled 61 ms ago
    sender(msg)
    out = CODEC.decode_safety(bytes(msg.data))
    assert out.state is dbc.SafetyState.STOP and out.speed_cap_mps == 0.0 and sender.stale_sends == 1
    assert out.reason & dbc.Reason.DEADLINE_MISS
    # a stalled FAULT stays FAULT (never less restrictive than the last decision)
    sender.update(policy.Decision(dbc.SafetyState.FAULT, 0.0, dbc.Reason.CONFIG_ERROR))
    sender._decided_ns = time.monotonic_ns() - 61_000_000
    sender(msg)
    out = CODEC.decode_safety(bytes(msg.data))
    assert out.state is dbc.SafetyState.FAULT and out.reason & dbc.Reason.DEADLINE_MISS
    wrong = can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes(8))
    with pytest.raises(allowlist.NotAllowedError):
        sender(wrong)


def test_bad_policy_section_gives_config_fault_not_a_crash():
    assert load_limits(SafetyProcessSettings(policy={"speed": {"max_speed_mps": 9.0}})) is None
    assert load_limits(SafetyProcessSettings(policy={"unknown_key": 1})) is None
    assert load_limits(SafetyProcessSettings()) is not None
    assert load_limits(SafetySettings()) == SafetyLimits()


def _drain(bus: can.BusABC, timeout_s: float = 2.0, frames: int = 5) -> list[can.Message]:
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < frames and time.monotonic() < deadline:
        if (m := bus.recv(0.05)) is not None:
            out.append(m)
    return out


def test_unencodable_decision_is_sent_as_fault_and_the_cyclic_frames_go_on():
    # an unknown class id (counted as an uncertain obstacle) does not fit the 4-bit NearestObstacleClass:
    # before, the modifier raised, python-can's task stopped and no frame was ever sent again
    allow = allowlist.send_allowlist(DB, dbc.SAFETY_NODE)
    counted: list[str] = []
    sender = CyclicCommand(CODEC, FrameLog(None), 60_000.0, allow, counted.append)
    sender.update(policy.Decision(dbc.SafetyState.STOP, 0.0, dbc.Reason.OBSTACLE_STOP, 1.0, 200))
    tx = can.Bus(interface="virtual", channel="fk_glue_encode")
    rx = can.Bus(interface="virtual", channel="fk_glue_encode")
    try:
        task = start_cyclic(tx, sender)
        frames = _drain(rx)
        task.stop()
    finally:
        tx.shutdown()
        rx.shutdown()
    assert len(frames) == 5
    decoded = [CODEC.decode_safety(bytes(m.data)) for m in frames]
    assert all(f.state is dbc.SafetyState.FAULT and f.reason & dbc.Reason.INTERNAL_ERROR for f in decoded)
    assert sender.encode_errors >= 5 and counted[0] == "can_tx_encode_error"


class _FlakyBus(VirtualBus):
    """A real virtual bus whose first two sends fail, like socketcan's ENOBUFS on a full queue."""

    failures = 2

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.failures > 0:
            self.failures -= 1
            raise can.CanOperationError("No buffer space available")
        super().send(msg, timeout)


def test_a_failed_send_does_not_end_the_cyclic_frames():
    allow = allowlist.send_allowlist(DB, dbc.SAFETY_NODE)
    counted: list[str] = []
    sender = CyclicCommand(CODEC, FrameLog(None), 60_000.0, allow, counted.append)
    tx = _FlakyBus(channel="fk_glue_flaky")
    rx = can.Bus(interface="virtual", channel="fk_glue_flaky")
    try:
        task = start_cyclic(tx, sender)
        frames = _drain(rx)
        task.stop()
    finally:
        tx.shutdown()
        rx.shutdown()
    assert len(frames) == 5 and sender.send_errors == 2 and counted.count("can_tx_send_error") == 2


def test_vehicle_does_not_keep_an_old_drive_when_valid_crc_frames_carry_garbage():
    # a frame with the right CRC and counter restarts the link timer even when its content is out of
    # range; the vehicle must then stop, not keep acting on the last good DRIVE frame
    svc = Service("vehicle", VehicleSimSettings(route={"waypoints_m": [[0, 0], [1, 0]]}))
    rx = CommandReceiver(CODEC, svc, FrameLog(None), cycle_ms=20.0)
    for counter in (0, 1, 2):  # the E2E sync phase: three in sequence
        drive = dbc.SafetyFrame(dbc.SafetyState.DRIVE, 2.0, None, 0, None, dbc.Reason(0), 100.0, counter)
        rx.on_message_received(raw(0x100, CODEC.encode_safety(drive)))
    ok, frame, _ = rx.link(now_ns())
    assert ok and D.target_speed(frame, ok, 1.5) == pytest.approx(1.5)
    for counter in (3, 4, 5):  # state 0 (invalid), CRC and counter right
        bad = bytearray(CODEC.encode_safety(drive))
        bad[1] &= 0x8F
        rx.on_message_received(
            raw(0x100, e2e.protect(CODEC.data_id(CODEC.safety), e2e.with_counter(bytes(bad), counter)))
        )
    ok, frame, _ = rx.link(now_ns())
    assert svc.counters["can_rx_out_of_range"] == 3
    assert D.target_speed(frame, ok, 1.5) == 0.0


def test_a_can_log_that_cannot_be_written_does_not_stop_the_cyclic_frames(tmp_path):
    # the modifier logs each frame before python-can sends it: a raising log skipped every send
    flog = FrameLog(tmp_path / "can.log")
    flog._writer.file.close()  # every later write fails, as on a disk that went away
    sender = CyclicCommand(CODEC, flog, 60_000.0, allowlist.send_allowlist(DB, dbc.SAFETY_NODE))
    tx = can.Bus(interface="virtual", channel="fk_glue_full")
    rx = can.Bus(interface="virtual", channel="fk_glue_full")
    try:
        task = start_cyclic(tx, sender)
        frames = _drain(rx)
        task.stop()
    finally:
        tx.shutdown()
        rx.shutdown()
    assert len(frames) == 5 and flog.errors >= 5 and sender.send_errors == 0


class _RecvFailsOnce(VirtualBus):
    """A real virtual bus whose first receive fails, like a transient socketcan error."""

    failed = False

    def _recv_internal(self, timeout):
        if not self.failed:
            self.failed = True
            raise can.CanOperationError("Network is down")
        return super()._recv_internal(timeout)


@pytest.mark.parametrize("side", ["safety", "vehicle"])
def test_a_receive_error_does_not_end_can_reception(side):
    if side == "safety":
        svc = Service("safety", SafetySettings())
        listener = VehicleStateReceiver(CODEC, svc, FrameLog(None))
        frames = [vehicle_frame(c) for c in range(3)]  # the E2E sync phase: three in sequence
    else:
        svc = Service("vehicle", VehicleSimSettings(route={"waypoints_m": [[0, 0], [1, 0]]}))
        listener = CommandReceiver(CODEC, svc, FrameLog(None), cycle_ms=20.0)
        frames = [
            raw(
                0x100,
                CODEC.encode_safety(
                    dbc.SafetyFrame(
                        dbc.SafetyState.SLOW, 0.5, 2.0, 4, None, dbc.Reason.OBSTACLE_SLOW, 100.0, c
                    )
                ),
            )
            for c in range(3)
        ]
    rx = _RecvFailsOnce(channel=f"fk_glue_rx_{side}")
    tx = can.Bus(interface="virtual", channel=f"fk_glue_rx_{side}")
    notifier = can.Notifier(rx, [listener], timeout=0.05)
    try:
        deadline = time.monotonic() + 2.0
        while not rx.failed and time.monotonic() < deadline:
            time.sleep(0.01)
        for frame in frames:
            tx.send(frame)
        while listener.latest is None and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        notifier.stop()
        rx.shutdown()
        tx.shutdown()
    assert listener.latest is not None and svc.counters["can_rx_error"] == 1
