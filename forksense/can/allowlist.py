"""CAN send and receive allowlists, derived from the DBC (data, not code).

A node may send exactly the messages the DBC lists with it as sender, with their id, id type and length;
it accepts exactly the messages that have a signal received by it. Remote, error and FD frames are never
allowed. `check_send` is called on every frame before it reaches the bus.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import can


class NotAllowedError(RuntimeError):
    """A frame that the send allowlist does not contain."""


@dataclass(frozen=True)
class Allowlist:
    entries: frozenset[tuple[int, bool, int]]  # (arbitration id, is extended, length in bytes)

    def allows(self, msg: can.Message) -> bool:
        if msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            return False
        return (msg.arbitration_id, bool(msg.is_extended_id), len(msg.data)) in self.entries

    def ids(self) -> set[int]:
        return {entry[0] for entry in self.entries}


def send_allowlist(db: Any, node: str) -> Allowlist:
    return Allowlist(
        frozenset((m.frame_id, bool(m.is_extended_frame), m.length) for m in db.messages if node in m.senders)
    )


def receive_allowlist(db: Any, node: str) -> Allowlist:
    return Allowlist(
        frozenset(
            (m.frame_id, bool(m.is_extended_frame), m.length)
            for m in db.messages
            if any(node in s.receivers for s in m.signals)
        )
    )


def check_send(allowlist: Allowlist, msg: can.Message) -> None:
    if not allowlist.allows(msg):
        kind = "extended" if msg.is_extended_id else "standard"
        raise NotAllowedError(f"CAN id {msg.arbitration_id:#x} ({kind}, {len(msg.data)} B) is not allowed")
