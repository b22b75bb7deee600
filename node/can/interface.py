"""Opening the CAN bus from config: `socketcan` on a truck, `virtual` in-process, `zenoh` across processes.

The send side goes through `GuardedSender`, which checks every frame against the DBC's send allowlist and
logs it; the receive side is filtered by the receive allowlist (kernel filters on socketcan, and always a
check in software: unknown ids are counted and dropped).
"""

from __future__ import annotations

from typing import Any, Literal

import can
from pydantic import BaseModel, ConfigDict, Field

from forksense.can.allowlist import Allowlist, check_send
from forksense.config import DEFAULT_VEHICLE
from forksense.contracts import topics
from node.can.log import FrameLog


class CanBusSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")

    interface: Literal["socketcan", "virtual", "zenoh"] = "zenoh"
    channel: str = "vcan0"
    zenoh_connect: list[str] | None = None  # zenoh interface only
    zenoh_listen: list[str] | None = None
    zenoh_mode: Literal["peer", "client"] = "peer"
    # None: the vehicle's own prefix from the key table, fk/<vehicle>/can (topics.can_prefix)
    zenoh_key_prefix: str | None = Field(None, pattern=r"^[A-Za-z0-9_/-]+$")
    log_path: str | None = None  # candump .log of every frame sent and received


def open_bus(
    settings: CanBusSettings,
    receive: Allowlist | None = None,
    session: Any = None,
    vehicle: str = DEFAULT_VEHICLE,
) -> can.BusABC:
    """The bus. `session` (zenoh only): share a service's Zenoh session when no endpoints are set;
    `vehicle`: whose CAN keys (fk/<vehicle>/can/<channel>/<id>) unless the settings name a prefix."""
    kwargs: dict[str, Any] = {}
    if receive is not None:
        kwargs["can_filters"] = [
            {"can_id": can_id, "can_mask": 0x1FFFFFFF if ext else 0x7FF, "extended": ext}
            for can_id, ext, _ in sorted(receive.entries)
        ]
    if settings.interface == "zenoh":
        kwargs.update(
            connect=settings.zenoh_connect,
            listen=settings.zenoh_listen,
            mode=settings.zenoh_mode,
            key_prefix=settings.zenoh_key_prefix or topics.can_prefix(vehicle),
        )
        if session is not None and settings.zenoh_connect is None and settings.zenoh_listen is None:
            kwargs["session"] = session
    return can.Bus(interface=settings.interface, channel=settings.channel, **kwargs)


class GuardedSender:
    """Checks each outgoing frame against the allowlist and logs it."""

    def __init__(self, bus: can.BusABC, allowlist: Allowlist, log: FrameLog) -> None:
        self.bus, self.allowlist, self.log = bus, allowlist, log

    def send(self, msg: can.Message, timestamp: float) -> None:
        check_send(self.allowlist, msg)
        self.bus.send(msg)
        self.log.sent(msg, timestamp)
