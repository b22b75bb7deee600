"""Operator reset requests from CAN (OperatorReset, proto/forksense.dbc) -> one decision's reset_fault.

Streams in: OperatorReset frames, from the CAN notifier thread (`receive`). Out: `take(now_ns)`, called by
the decision loop once per cycle, True for exactly one decision per press (policy.Inputs.reset_fault).
Pure apart from a lock (two threads): no bus, no clock; the caller passes the time in.

A press is the edge from NONE to RESET: an accepted RESET frame right after an accepted NONE frame, both
on one unbroken link (no silence longer than the message's E2ETimeoutMs between them). After a silence
or a Request that is neither value, the button's state is unknown until a NONE frame comes: so the E2E
sync phase (forksense/can/e2e.py: after a silence or a wrong sequence, frames are accepted only from the
sync_frames-th consecutive one on) never lets a single frame, injected or replayed, make a press; a
RESET that goes on through a link loss is not a second press; and a controller stuck at RESET resets
nothing after the first time. A press arms one request; it is taken by the next decision, or dropped
once it is older than the timeout: a decision loop that stalled must not reset seconds after the press.
Whether a request resets anything is the policy's business (a latched FAULT or manual person STOP, at
standstill only).
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from forksense.can import dbc, e2e


class ResetRequests:
    """OperatorReset frames -> reset requests, one per press. `count` is Service.count."""

    def __init__(self, codec: dbc.CanCodec, count: Callable[[str], None]) -> None:
        msg = codec.reset
        self.codec, self.count = codec, count
        self.frame_id: int = msg.frame_id
        self.timeout_ns = codec.timeout_ms(msg) * 1_000_000
        self.e2e = e2e.E2EReceiver(codec.data_id(msg), msg.length, self.timeout_ns)
        self.presses = 0  # requests armed so far (one per press)
        self._idle = False  # an accepted NONE frame was the last accepted frame, on an unbroken link
        self._last_ns: int | None = None  # the last accepted frame
        self._armed_ns: int | None = None  # receipt of the request not yet taken
        self._lock = threading.Lock()

    def receive(self, payload: bytes, now_ns: int) -> None:
        with self._lock:
            status = self.e2e.receive(payload, now_ns)
            if not status.accepted:
                self.count(f"operator_reset_rx_{status.value}")
                return
            if self._last_ns is None or now_ns - self._last_ns > self.timeout_ns:
                self._idle = False  # after a silence the button's state is unknown until NONE comes
            self._last_ns = now_ns
            try:
                request = self.codec.decode_reset(payload).request
            except dbc.FrameError:  # a value a stuck or flipped bit gives: the state is unknown
                self.count("operator_reset_rx_out_of_range")
                self._idle = False
                return
            if request is dbc.ResetRequest.RESET and self._idle:
                self._armed_ns = now_ns
                self.presses += 1
                self.count("operator_reset")
            self._idle = request is dbc.ResetRequest.NONE

    def take(self, now_ns: int) -> bool:
        """True once per press: for the first decision after it, within the timeout of its receipt."""
        with self._lock:
            armed, self._armed_ns = self._armed_ns, None
        if armed is None:
            return False
        if now_ns - armed > self.timeout_ns:
            self.count("operator_reset_expired")
            return False
        return True
