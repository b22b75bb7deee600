"""A candump-format log (`can.Logger`, .log) of every CAN frame a process sends and receives.

Sent frames are written with direction T, received ones with R. Thread-safe: the cyclic sender thread and
the Notifier thread both write. `FrameLog(None)` logs nothing, so callers need no `if`.
"""

from __future__ import annotations

import copy
import threading
from pathlib import Path

import can


class FrameLog(can.Listener):
    def __init__(self, path: str | Path | None) -> None:
        self._lock = threading.Lock()
        self._writer: can.Listener | None = None
        self.frames = 0
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            self._writer = can.Logger(str(path))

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
            if self._writer is not None:
                self._writer.on_message_received(msg)

    def stop(self) -> None:
        with self._lock:
            if self._writer is not None:
                self._writer.stop()
                self._writer = None
