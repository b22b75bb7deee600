"""AUTOSAR E2E profile 1 style protection of CAN payloads (pure: no I/O, no clock).

Layout used by every protected frame of proto/forksense.dbc (checked when the DBC is loaded):
byte 0 = CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF) over the 16-bit data id (low byte first)
and payload bytes 1..N-1; the low nibble of byte 1 = alive counter 0..14 (15 is never sent).

`E2EReceiver` is the receiver state machine: it discards a bad CRC, a bad length, an invalid or repeated
counter, flags accepted frames after lost ones, and reports a timeout when no frame was accepted for
`timeout_ns`. After the start, a timeout (no CRC-valid frame for `timeout_ns`) or a counter jump beyond
`max_delta_counter`, it is out of sync: frames are accepted again only from the `sync_frames`-th
consecutive frame in sequence on (AUTOSAR E2E's sync phase). So neither one good frame after a wrong
sequence, nor a single frame replayed or injected after a silence, is ever accepted. (A replayed run of
`sync_frames` consecutive frames is not distinguishable with a 4-bit counter: the profile's limit.)
The caller passes the time in; each outcome is counted.
"""

from __future__ import annotations

import collections
import enum
from dataclasses import dataclass, field

from crc import Calculator, Configuration

CRC8_SAE_J1850 = Configuration(
    width=8, polynomial=0x1D, init_value=0xFF, final_xor_value=0xFF, reverse_input=False, reverse_output=False
)
_CALC = Calculator(CRC8_SAE_J1850, optimized=True)

CRC_BYTE = 0
COUNTER_BYTE = 1
COUNTER_MODULO = 15  # profile 1: counter 0..14


def crc8(data: bytes) -> int:
    """CRC-8 SAE J1850 of `data`."""
    return int(_CALC.checksum(data))


def frame_crc(data_id: int, payload: bytes) -> int:
    """The CRC a frame should carry: over the data id (low byte first) and every byte but the CRC byte."""
    return crc8(bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)) + bytes(payload[COUNTER_BYTE:]))


def counter_of(payload: bytes) -> int:
    return payload[COUNTER_BYTE] & 0x0F


def with_counter(payload: bytes, counter: int) -> bytes:
    """`payload` with the alive counter replaced (the CRC is not updated: call `protect` after)."""
    if not 0 <= counter < COUNTER_MODULO:
        raise ValueError(f"alive counter {counter} outside 0..{COUNTER_MODULO - 1}")
    out = bytearray(payload)
    out[COUNTER_BYTE] = (out[COUNTER_BYTE] & 0xF0) | counter
    return bytes(out)


def protect(data_id: int, payload: bytes) -> bytes:
    """`payload` with its CRC byte set."""
    out = bytearray(payload)
    out[CRC_BYTE] = frame_crc(data_id, payload)
    return bytes(out)


def next_counter(counter: int) -> int:
    return (counter + 1) % COUNTER_MODULO


class E2EStatus(enum.Enum):
    OK = "ok"
    INITIAL = "initial"  # first frame after the start or a timeout: not accepted, the sync phase starts
    SYNC = "sync"  # in the sync phase, not yet sync_frames consecutive frames: not accepted
    OK_SOME_LOST = "ok_some_lost"  # accepted, but 1..max_delta-1 frames were lost
    WRONG_CRC = "wrong_crc"
    BAD_LENGTH = "bad_length"
    INVALID_COUNTER = "invalid_counter"
    REPEATED = "repeated"
    WRONG_SEQUENCE = "wrong_sequence"  # counter jump too large: discarded, the sync phase starts

    @property
    def accepted(self) -> bool:
        return self in (E2EStatus.OK, E2EStatus.OK_SOME_LOST)


@dataclass
class E2EReceiver:
    """Receiver side of one protected message. Not thread-safe: one owner calls it."""

    data_id: int
    length: int
    timeout_ns: int
    max_delta_counter: int = 2  # delta 1 = no loss; up to this many counts accepted and flagged
    sync_frames: int = 3  # consecutive in-sequence frames (the first included) before acceptance
    last_counter: int | None = None
    last_ok_ns: int | None = None
    last_seen_ns: int | None = None  # last CRC-valid frame that moved the counter (synced or not)
    run: int = 0  # consecutive in-sequence frames so far; >= sync_frames: in sync
    counts: collections.Counter[str] = field(default_factory=collections.Counter)

    def __post_init__(self) -> None:
        if self.sync_frames < 1 or self.max_delta_counter < 1:
            raise ValueError("sync_frames and max_delta_counter must be at least 1")

    def receive(self, payload: bytes, now_ns: int) -> E2EStatus:
        status = self._classify(payload, now_ns)
        self.counts[status.value] += 1
        if status not in _DISCARDED:
            self.last_counter, self.last_seen_ns = counter_of(payload), now_ns
        if status.accepted:
            self.last_ok_ns = now_ns
        return status

    def _classify(self, payload: bytes, now_ns: int) -> E2EStatus:
        if len(payload) != self.length:
            return E2EStatus.BAD_LENGTH
        if payload[CRC_BYTE] != frame_crc(self.data_id, payload):
            return E2EStatus.WRONG_CRC
        counter = counter_of(payload)
        if counter >= COUNTER_MODULO:
            return E2EStatus.INVALID_COUNTER
        silent = self.last_seen_ns is None or now_ns - self.last_seen_ns > self.timeout_ns
        if self.last_counter is None or silent:
            self.run = 1
            return E2EStatus.OK if self.run >= self.sync_frames else E2EStatus.INITIAL
        delta = (counter - self.last_counter) % COUNTER_MODULO
        if delta == 0:
            return E2EStatus.REPEATED
        if delta > self.max_delta_counter:
            self.run = 1
            return E2EStatus.WRONG_SEQUENCE
        if self.run < self.sync_frames:  # sync phase: only an unbroken run counts
            self.run = self.run + 1 if delta == 1 else 1
            return E2EStatus.OK if self.run >= self.sync_frames else E2EStatus.SYNC
        return E2EStatus.OK if delta == 1 else E2EStatus.OK_SOME_LOST

    def timed_out(self, now_ns: int) -> bool:
        """True before the first accepted frame and when the last one is older than the timeout."""
        return self.last_ok_ns is None or now_ns - self.last_ok_ns > self.timeout_ns


_DISCARDED = frozenset(
    {E2EStatus.BAD_LENGTH, E2EStatus.WRONG_CRC, E2EStatus.INVALID_COUNTER, E2EStatus.REPEATED}
)
