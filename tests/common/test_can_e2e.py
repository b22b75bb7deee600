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


def synced(first: int = 0, t0: int = 0) -> E2EReceiver:
    """A receiver past its sync phase: counters first, first+1, first+2 at 20 ms; returns at t0 + 40 ms."""
    rx = receiver()
    got = [rx.receive(frame((first + k) % 15), t0 + k * 20 * MS) for k in range(3)]
    assert got == [E2EStatus.INITIAL, E2EStatus.SYNC, E2EStatus.OK]
    return rx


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
    assert statuses[:2] == [E2EStatus.INITIAL, E2EStatus.SYNC]  # the sync phase: 3 in a row
    assert all(s is E2EStatus.OK for s in statuses[2:])
    assert rx.counts["ok"] == 18


def test_corrupted_crc_is_discarded():
    rx = synced()
    bad = bytearray(frame(3))
    bad[4] ^= 0x01
    assert rx.receive(bytes(bad), 60 * MS) is E2EStatus.WRONG_CRC
    assert not E2EStatus.WRONG_CRC.accepted
    assert rx.last_counter == 2


def test_repeated_counter_is_discarded():
    rx = synced(3)
    assert rx.receive(frame(5), 60 * MS) is E2EStatus.REPEATED
    assert rx.last_ok_ns == 40 * MS


def test_small_jump_is_flagged_large_jump_discarded_then_a_sync_phase():
    """Finding: after WRONG_SEQUENCE one good frame resynchronised. Now it takes a run of three."""
    rx = synced()
    assert rx.receive(frame(4), 60 * MS) is E2EStatus.OK_SOME_LOST
    assert rx.receive(frame(11), 80 * MS) is E2EStatus.WRONG_SEQUENCE
    assert rx.last_ok_ns == 60 * MS
    assert rx.receive(frame(12), 100 * MS) is E2EStatus.SYNC  # one good frame: not yet
    assert rx.receive(frame(14), 120 * MS) is E2EStatus.SYNC  # a gap restarts the run
    assert rx.receive(frame(0), 140 * MS) is E2EStatus.SYNC
    assert rx.receive(frame(1), 160 * MS) is E2EStatus.OK
    assert rx.last_ok_ns == 160 * MS


def test_invalid_counter_and_length():
    rx = receiver()
    raw = bytearray(8)
    raw[1] = 0x0F
    assert rx.receive(e2e.protect(DATA_ID, bytes(raw)), 0) is E2EStatus.INVALID_COUNTER
    assert rx.receive(frame(1)[:7], 0) is E2EStatus.BAD_LENGTH
    assert rx.counts == {"invalid_counter": 1, "bad_length": 1}


def test_silence_times_out_and_a_replayed_frame_is_not_accepted():
    """Finding: after a timeout any CRC-valid frame was accepted, an old replayed one included."""
    rx = synced()
    assert not rx.timed_out(140 * MS)
    assert rx.timed_out(140 * MS + 1)
    old = frame(1)  # recorded earlier, CRC-valid
    assert rx.receive(old, 300 * MS) is E2EStatus.INITIAL and not E2EStatus.INITIAL.accepted
    assert rx.timed_out(300 * MS) and rx.last_ok_ns == 40 * MS
    assert rx.receive(frame(9), 320 * MS) is E2EStatus.WRONG_SEQUENCE  # the live sender again
    assert [rx.receive(frame(c), (340 + 20 * k) * MS) for k, c in enumerate((10, 11))] == [
        E2EStatus.SYNC,
        E2EStatus.OK,
    ]


def test_silence_during_the_sync_phase_restarts_it():
    rx = receiver()
    assert rx.receive(frame(0), 0) is E2EStatus.INITIAL
    assert rx.receive(frame(1), 200 * MS) is E2EStatus.INITIAL
    assert rx.receive(frame(2), 220 * MS) is E2EStatus.SYNC
    assert rx.receive(frame(3), 240 * MS) is E2EStatus.OK


def test_one_sync_frame_accepts_at_once_and_bad_settings_are_refused():
    rx = E2EReceiver(data_id=DATA_ID, length=8, timeout_ns=100 * MS, sync_frames=1)
    assert rx.receive(frame(0), 0) is E2EStatus.OK
    assert rx.receive(frame(7), 20 * MS) is E2EStatus.WRONG_SEQUENCE
    assert rx.receive(frame(8), 40 * MS) is E2EStatus.OK
    for bad in ({"sync_frames": 0}, {"max_delta_counter": 0}):
        with pytest.raises(ValueError, match="at least 1"):
            E2EReceiver(data_id=DATA_ID, length=8, timeout_ns=1, **bad)
