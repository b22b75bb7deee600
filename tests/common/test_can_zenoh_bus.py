"""ZenohBus (CAN over Zenoh on 127.0.0.1) with unmodified python-can tools, and the bus helpers."""

import time

import can
import pytest

from forksense.can import allowlist, dbc, e2e
from node.can.interface import CanBusSettings, GuardedSender, open_bus
from node.can.log import FrameLog
from node.can.zenoh_bus import decode_frame, encode_frame

DB = dbc.load_database()
CODEC = dbc.CanCodec(DB)


@pytest.fixture
def pair(free_port):
    port = free_port
    a = can.Bus(interface="zenoh", channel="vcan0", listen=[f"tcp/127.0.0.1:{port}"], connect=[])
    b = can.Bus(interface="zenoh", channel="vcan0", connect=[f"tcp/127.0.0.1:{port}"], listen=[])
    deadline = time.monotonic() + 5
    probe = can.Message(arbitration_id=0x7FF, data=b"")
    while time.monotonic() < deadline:  # wait until the two sessions see each other
        a.send(probe)
        if b.recv(0.05) is not None:
            break
    while b.recv(0.05) is not None:
        pass
    yield a, b
    a.shutdown()
    b.shutdown()


def safety_frame(counter: int) -> dbc.SafetyFrame:
    return dbc.SafetyFrame(dbc.SafetyState.STOP, 0.0, None, 0, None, dbc.Reason.NO_INPUT, 0.0, counter)


def test_wire_format_roundtrip_and_malformed():
    msg = can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\x01\x02", channel="x")
    sender, out = decode_frame(encode_frame(msg, 42, 1.5), "vcan0", 2.0)
    assert sender == 42 and out.arbitration_id == 0x1ABCDE and out.is_extended_id and out.data == b"\x01\x02"
    assert out.timestamp == 2.0 and out.is_rx
    remote = can.Message(arbitration_id=0x10, is_remote_frame=True, dlc=8)
    assert decode_frame(encode_frame(remote, 1, 0.0), "c", 0.0)[1].is_remote_frame
    with pytest.raises(ValueError):
        decode_frame(b"short", "vcan0", 0.0)


def test_periodic_with_modifier_notifier_logger_cantools(pair, tmp_path):
    a, b = pair
    path = tmp_path / "can.log"
    # 1 s timeout: this checks order and content on the bus; a loaded box can delay one 20 ms send by
    # more than the 100 ms E2E timeout, which would (rightly) restart the sync phase
    rx = e2e.E2EReceiver(CODEC.data_id(CODEC.safety), 8, 1_000_000_000)
    buf = can.BufferedReader()
    logger = can.Logger(str(path))
    notifier = can.Notifier(b, [buf, logger])
    counter = [0]
    msg = can.Message(arbitration_id=0x100, is_extended_id=False, data=CODEC.encode_safety(safety_frame(0)))

    def modifier(m: can.Message) -> None:
        counter[0] = e2e.next_counter(counter[0])
        m.data[:] = CODEC.encode_safety(safety_frame(counter[0]))

    task = a.send_periodic(msg, 0.02, modifier_callback=modifier)
    time.sleep(0.5)
    task.stop()
    time.sleep(0.1)
    notifier.stop()
    logger.stop()
    frames = []
    while (m := buf.get_message(0)) is not None:
        frames.append(m)
    assert len(frames) >= 10
    statuses = [rx.receive(bytes(m.data), int(m.timestamp * 1e9)) for m in frames]
    assert all(s.accepted for s in statuses[rx.sync_frames - 1 :]), rx.counts  # after the sync phase
    decoded = DB.decode_message(frames[-1].arbitration_id, frames[-1].data)
    assert decoded["State"] == "STOP"
    logged = list(can.LogReader(str(path)))
    assert [bytes(m.data) for m in logged] == [bytes(m.data) for m in frames]
    period = (frames[-1].timestamp - frames[0].timestamp) / (len(frames) - 1)
    print(f"ZenohBus in-process send_periodic period: {period * 1e3:.2f} ms over {len(frames)} frames")


def test_own_messages_filtered_and_malformed_counted(pair):
    a, b = pair
    a.send(can.Message(arbitration_id=0x200, data=bytes(8)))
    assert a.recv(0.2) is None  # receive_own_messages is off
    assert b.recv(1.0).arbitration_id == 0x200
    a._session.put(f"{b.key}/bad", b"junk")  # a payload that is not a frame
    deadline = time.monotonic() + 2
    while b.malformed == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert b.malformed == 1


def test_receive_filters_from_allowlist_drop_unknown_ids(pair):
    a, b = pair
    b.set_filters([{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}])
    a.send(can.Message(arbitration_id=0x300, is_extended_id=False, data=bytes(8)))
    a.send(can.Message(arbitration_id=0x200, is_extended_id=True, data=bytes(8)))
    a.send(can.Message(arbitration_id=0x200, is_extended_id=False, data=bytes(8)))
    got = b.recv(1.0)
    assert (got.arbitration_id, got.is_extended_id) == (0x200, False)
    assert b.recv(0.1) is None


def test_open_virtual_bus_guarded_sender_and_log(tmp_path):
    settings = CanBusSettings(interface="virtual", channel="t_guard", log_path=str(tmp_path / "x.log"))
    recv_allow = allowlist.receive_allowlist(DB, dbc.VEHICLE_NODE)
    tx = open_bus(settings)
    rx = open_bus(settings, receive=recv_allow)
    log = FrameLog(settings.log_path)
    sender = GuardedSender(tx, allowlist.send_allowlist(DB, dbc.SAFETY_NODE), log)
    sender.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(8)), 1.0)
    with pytest.raises(allowlist.NotAllowedError):
        sender.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes(8)), 2.0)
    got = rx.recv(1.0)
    log.on_message_received(got)
    log.stop()
    log.stop()
    lines = (tmp_path / "x.log").read_text().splitlines()
    assert len(lines) == 2 and lines[0].endswith(" T") and lines[1].endswith(" R")
    assert log.frames == 2
    FrameLog(None).sent(got, 0.0)  # the do-nothing log
    tx.shutdown()
    rx.shutdown()


def test_zenoh_settings_passed_through(free_port):
    port = free_port
    s = CanBusSettings(
        interface="zenoh", channel="fk/fk9/can/can1", zenoh_listen=[f"tcp/127.0.0.1:{port}"], zenoh_connect=[]
    )
    bus = open_bus(s, receive=allowlist.receive_allowlist(DB, dbc.SAFETY_NODE))
    assert bus.key == "fk/fk9/can/can1"
    bus.shutdown()
    bus.shutdown()  # idempotent


def test_a_starved_receiver_holds_a_bounded_number_of_frames(free_port):
    """While the receiving side takes nothing, Zenoh's ring channel keeps only the newest `queue_depth`
    frames (a zenoh-python callback would have queued every one of them, without bound)."""
    import threading

    port = free_port
    depth = 8
    a = can.Bus(interface="zenoh", channel="vcan0", listen=[f"tcp/127.0.0.1:{port}"], connect=[])
    b = can.Bus(interface="zenoh", channel="vcan0", connect=[f"tcp/127.0.0.1:{port}"], queue_depth=depth)
    try:
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and b.recv(0.05) is None:
            a.send(can.Message(arbitration_id=0x7FF, data=b""))
        while b.recv(0.05) is not None:
            pass
        gate, taken = threading.Event(), []
        on_sample = b._on_sample

        def starved(sample):
            gate.wait()
            taken.append(sample)
            on_sample(sample)

        b._on_sample = starved
        for i in range(200):
            a.send(can.Message(arbitration_id=0x200, data=i.to_bytes(2, "little")))
        time.sleep(1.0)  # all 200 have reached the receiving session by now
        gate.set()
        time.sleep(0.5)
        assert 1 <= len(taken) <= depth + 1, len(taken)
        got = [int.from_bytes(m.data, "little") for m in iter(lambda: b.recv(0.05), None)]
        assert len(got) + b.dropped == len(taken)  # what the full queue refused is counted
        assert got and min(got[1:] or got) >= 200 - depth - 1, got  # the newest (after the first taken)
    finally:
        a.shutdown()
        b.shutdown()


def test_a_sample_that_fails_is_counted_and_receiving_goes_on(pair):
    a, b = pair
    on_sample, calls = b._on_sample, []

    def first_fails(sample):
        calls.append(sample)
        if len(calls) == 1:
            raise RuntimeError("a bug in one sample's handling")
        on_sample(sample)

    b._on_sample = first_fails
    a.send(can.Message(arbitration_id=0x201, data=b"\x01"))
    a.send(can.Message(arbitration_id=0x201, data=b"\x02"))
    got = b.recv(2.0)
    assert got is not None and bytes(got.data) == b"\x02"  # the feeder thread lived on
    assert b.malformed == 1


def test_a_frame_whose_id_is_not_its_keys_is_dropped(pair):
    """The router's ACL allows each unit the keys of the ids it sends: a frame of id 0x100 (the safety
    command) put on the key of 0x200 (a key the vehicle unit may put) must not arrive as 0x100."""
    a, b = pair
    forged = can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(8))
    a._session.put(f"{b.key}/200", encode_frame(forged, 12345, time.time()))
    a.send(can.Message(arbitration_id=0x200, is_extended_id=False, data=bytes(8)))
    got = b.recv(1.0)
    assert got is not None and got.arbitration_id == 0x200
    assert b.recv(0.2) is None and b.mismatched == 1
