"""AUTOSAR E2E profile 1 style protection of CAN payloads (pure: no I/O, no clock).

Layout used by every protected frame of proto/forksense.dbc (checked when the DBC is loaded):
byte 0 = CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF) over the 16-bit data id (low byte first)
and payload bytes 1..N-1; the low nibble of byte 1 = alive counter 0..14 (15 is never sent).

`E2EReceiver` is the receiver state machine: it discards a bad CRC, a bad length, an invalid or repeated
counter and a counter jump beyond `max_delta_counter` (then resynchronises on that frame), flags accepted
frames after lost ones, and reports a timeout when no frame was accepted for `timeout_ns`. The caller
passes the time in; each outcome is counted.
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
    INITIAL = "initial"  # first frame after start or timeout: accepted
    OK_SOME_LOST = "ok_some_lost"  # accepted, but 1..max_delta-1 frames were lost
    WRONG_CRC = "wrong_crc"
    BAD_LENGTH = "bad_length"
    INVALID_COUNTER = "invalid_counter"
    REPEATED = "repeated"
    WRONG_SEQUENCE = "wrong_sequence"  # counter jump too large: discarded, resynchronised

    @property
    def accepted(self) -> bool:
        return self in (E2EStatus.OK, E2EStatus.INITIAL, E2EStatus.OK_SOME_LOST)


@dataclass
class E2EReceiver:
    """Receiver side of one protected message. Not thread-safe: one owner calls it."""

    data_id: int
    length: int
    timeout_ns: int
    max_delta_counter: int = 2  # delta 1 = no loss; up to this many counts accepted and flagged
    last_counter: int | None = None
    last_ok_ns: int | None = None
    counts: collections.Counter[str] = field(default_factory=collections.Counter)

    def receive(self, payload: bytes, now_ns: int) -> E2EStatus:
        status = self._classify(payload, now_ns)
        self.counts[status.value] += 1
        if status.accepted or status is E2EStatus.WRONG_SEQUENCE:
            self.last_counter = counter_of(payload)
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
        if self.last_counter is None or self.timed_out(now_ns):
            return E2EStatus.INITIAL
        delta = (counter - self.last_counter) % COUNTER_MODULO
        if delta == 0:
            return E2EStatus.REPEATED
        if delta == 1:
            return E2EStatus.OK
        if delta <= self.max_delta_counter:
            return E2EStatus.OK_SOME_LOST
        return E2EStatus.WRONG_SEQUENCE

    def timed_out(self, now_ns: int) -> bool:
        """True before the first accepted frame and when the last one is older than the timeout."""
        return self.last_ok_ns is None or now_ns - self.last_ok_ns > self.timeout_ns
