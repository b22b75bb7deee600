"""E2E protection and the receiver state machine (forksense/can/e2e.py)."""

import pytest

from forksense.can import e2e
from forksense.can.e2e import E2EReceiver, E2EStatus

DATA_ID = 0x1101
MS = 1_000_000


def frame(counter: int, body: bytes = b"\x00\x10\x20\x30\x40\x50") -> bytes:
    raw = bytes([0, 0xA0]) + body
    return e2e.protect(DATA_ID, e2e.with_counter(raw, counter))


def receiver() -> E2EReceiver:
    return E2EReceiver(data_id=DATA_ID, length=8, timeout_ns=100 * MS)


def test_crc8_sae_j1850_check_value():
    assert e2e.crc8(b"123456789") == 0x4B


def test_crc_covers_data_id_and_payload():
    f = frame(3)
    assert e2e.frame_crc(DATA_ID, f) == f[0]
    assert e2e.frame_crc(DATA_ID + 1, f) != f[0]
    # the data id enters low byte first
    assert f[0] == e2e.crc8(bytes([0x01, 0x11]) + f[1:])


def test_counter_is_low_nibble_and_keeps_high_nibble():
    f = frame(7)
    assert e2e.counter_of(f) == 7
    assert f[1] & 0xF0 == 0xA0


@pytest.mark.parametrize("bad", [-1, 15, 16])
def test_with_counter_rejects_out_of_range(bad):
    with pytest.raises(ValueError):
        e2e.with_counter(bytes(8), bad)


def test_next_counter_wraps_at_15():
    assert [e2e.next_counter(c) for c in (0, 13, 14)] == [1, 14, 0]


def test_sequence_ok_and_wrap():
    rx = receiver()
    statuses = [rx.receive(frame(c % 15), (i + 1) * 20 * MS) for i, c in enumerate(range(0, 20))]
    assert statuses[0] is E2EStatus.INITIAL
    assert all(s is E2EStatus.OK for s in statuses[1:])
    assert rx.counts["ok"] == 19


def test_corrupted_crc_is_discarded():
    rx = receiver()
    rx.receive(frame(0), 0)
    bad = bytearray(frame(1))
    bad[4] ^= 0x01
    assert rx.receive(bytes(bad), 20 * MS) is E2EStatus.WRONG_CRC
    assert not E2EStatus.WRONG_CRC.accepted
    assert rx.last_counter == 0


def test_repeated_counter_is_discarded():
    rx = receiver()
    rx.receive(frame(5), 0)
    assert rx.receive(frame(5), 20 * MS) is E2EStatus.REPEATED
    assert rx.last_ok_ns == 0


def test_small_jump_is_flagged_large_jump_discarded_then_resync():
    rx = receiver()
    rx.receive(frame(0), 0)
    assert rx.receive(frame(2), 20 * MS) is E2EStatus.OK_SOME_LOST
    assert rx.receive(frame(9), 40 * MS) is E2EStatus.WRONG_SEQUENCE
    assert rx.last_ok_ns == 20 * MS
    assert rx.receive(frame(10), 60 * MS) is E2EStatus.OK


def test_invalid_counter_and_length():
    rx = receiver()
    raw = bytearray(8)
    raw[1] = 0x0F
    assert rx.receive(e2e.protect(DATA_ID, bytes(raw)), 0) is E2EStatus.INVALID_COUNTER
    assert rx.receive(frame(1)[:7], 0) is E2EStatus.BAD_LENGTH
    assert rx.counts == {"invalid_counter": 1, "bad_length": 1}


def test_silence_times_out_and_next_frame_is_initial():
    rx = receiver()
    assert rx.timed_out(0)
    rx.receive(frame(0), 0)
    assert not rx.timed_out(100 * MS)
    assert rx.timed_out(100 * MS + 1)
    assert rx.receive(frame(0), 300 * MS) is E2EStatus.INITIAL
    assert not rx.timed_out(300 * MS)
