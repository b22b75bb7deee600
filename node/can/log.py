"""A candump-format log (`can.Logger`, .log) of every CAN frame a process sends and receives.

Sent frames are written with direction T, received ones with R. An existing log is appended to (a
process restarted after a crash must not erase the frames that led up to it). Thread-safe: the cyclic
sender thread and the Notifier thread both write. `FrameLog(None)` logs nothing, so callers need no
`if`. A write that fails (disk full, file gone) is counted in `errors` and logged once, never raised: the
log is diagnostic, and an exception here would stop the safety frames (cyclic sender) or the vehicle
state (Notifier thread).
"""

from __future__ import annotations

import copy
import logging
import threading
from pathlib import Path

import can

log = logging.getLogger("forksense")


class FrameLog(can.Listener):
    def __init__(self, path: str | Path | None) -> None:
        self._lock = threading.Lock()
        self._writer: can.Listener | None = None
        self.frames = 0
        self.errors = 0  # writes that failed; the frames themselves went on
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            # appended to, never truncated: a restarted safety stage keeps the frames before its crash
            self._writer = can.Logger(str(path), append=True)

    def sent(self, msg: can.Message, timestamp: float) -> None:
        out = copy.copy(msg)
        out.is_rx = False
        out.timestamp = timestamp
        self._write(out)

    def on_message_received(self, msg: can.Message) -> None:
        self._write(msg)

    def _write(self, msg: can.Message) -> None:
        with self._lock:
            self.frames += 1
            if self._writer is None:
                return
            try:
                self._writer.on_message_received(msg)
            except (OSError, ValueError) as exc:  # ENOSPC, EIO; ValueError: write to a closed file
                self.errors += 1
                if self.errors == 1:
                    log.error("CAN frame log: write failed, frames go on unlogged: %s", exc)

    def stop(self) -> None:
        with self._lock:
            if self._writer is not None:
                try:
                    self._writer.stop()
                except (OSError, ValueError):  # the final flush on a full disk
                    self.errors += 1
                self._writer = None
