"""`ZenohBus`: a python-can bus that carries CAN frames over Zenoh (loopback tests, simulated vehicle).

Registered as python-can interface "zenoh" (pyproject entry point `can.interface`), so unmodified
python-can code works with it: `send_periodic` (with a modifier callback), `Notifier`, `can.Logger`,
cantools. Usage: `can.Bus(interface="zenoh", channel="vcan0", connect=["tcp/127.0.0.1:7447"])`.

Key expressions: one key per frame id under the channel prefix, `<prefix>/<id in hex>`, so a Zenoh
access-control rule can restrict who may put which id. `channel` is either a full key prefix
("fk/fk1/can/vcan0") or a bare name below `key_prefix`, by default the vehicle's own prefix from the key
table (forksense.contracts.topics KEYS "can": `fk/<vehicle>/can/<channel>`). Frames are put
with congestion control BLOCK, real-time priority, express. Session: multicast scouting off, explicit
endpoints (node/session.py rules), no shared memory (frames are 16-80 bytes); `session=` reuses a
service's open session instead (the bus then leaves it open).

Wire format (little endian): u64 sender id, f64 send time (s), u32 arbitration id, u8 flags, u8 dlc, data.
"""

from __future__ import annotations

import os
import queue
import struct
import threading
import time
from typing import Any

import can

from forksense.config import DEFAULT_VEHICLE
from forksense.contracts import topics

_HEADER = struct.Struct("<QdIBB")
_EXT, _REMOTE, _ERROR, _FD, _BRS, _ESI = (1 << i for i in range(6))


def encode_frame(msg: can.Message, sender: int, sent_s: float) -> bytes:
    flags = (
        (_EXT if msg.is_extended_id else 0)
        | (_REMOTE if msg.is_remote_frame else 0)
        | (_ERROR if msg.is_error_frame else 0)
        | (_FD if msg.is_fd else 0)
        | (_BRS if msg.bitrate_switch else 0)
        | (_ESI if msg.error_state_indicator else 0)
    )
    return _HEADER.pack(sender, sent_s, msg.arbitration_id, flags, msg.dlc) + bytes(msg.data)


def decode_frame(payload: bytes, channel: str, received_s: float) -> tuple[int, can.Message]:
    """(sender id, message stamped with the receive time, as SocketCAN does); ValueError if malformed."""
    if len(payload) < _HEADER.size or len(payload) > _HEADER.size + 64:
        raise ValueError(f"CAN-over-Zenoh payload of {len(payload)} bytes")
    sender, _sent_s, can_id, flags, dlc = _HEADER.unpack_from(payload)
    data = payload[_HEADER.size :]
    msg = can.Message(
        timestamp=received_s,
        arbitration_id=can_id,
        is_extended_id=bool(flags & _EXT),
        is_remote_frame=bool(flags & _REMOTE),
        is_error_frame=bool(flags & _ERROR),
        is_fd=bool(flags & _FD),
        bitrate_switch=bool(flags & _BRS),
        error_state_indicator=bool(flags & _ESI),
        dlc=dlc,
        data=None if flags & _REMOTE else data,
        channel=channel,
        is_rx=True,
        check=True,
    )
    return sender, msg


class ZenohBus(can.BusABC):
    """CAN over Zenoh. Thread-safe send; received frames queue up to `queue_depth` (drops counted) behind
    a Zenoh ring channel of the same depth (a starved receiver loses the oldest frames, uncounted)."""

    def __init__(
        self,
        channel: str = "vcan0",
        *,
        key_prefix: str | None = None,
        vehicle: str = DEFAULT_VEHICLE,
        connect: list[str] | None = None,
        listen: list[str] | None = None,
        mode: str = "peer",
        config_file: str | None = None,
        session: Any = None,
        receive_own_messages: bool = False,
        queue_depth: int = 4096,
        **kwargs: Any,
    ) -> None:
        import zenoh

        from node.session import ZenohSettings, build_config, start_feeder

        self.channel_info = f"zenoh {channel}"
        self.channel = str(channel)
        prefix = key_prefix or topics.can_prefix(vehicle)
        self.key = self.channel if "/" in self.channel else f"{prefix}/{self.channel}"
        self._zenoh = zenoh
        # a service passes its own session in (and closes it itself); a bare bus opens its own
        self._owns_session = session is None
        if session is None:
            settings = ZenohSettings(
                config_file=config_file,
                mode=mode,
                connect=connect,
                listen=listen,
                shm_enabled=False,
                shm_pool_mib=16,
            )
            session = zenoh.open(build_config(settings))
        self._session = session
        self._sender = int.from_bytes(os.urandom(8), "little")
        self._own = receive_own_messages
        self._queue: queue.Queue[can.Message] = queue.Queue(maxsize=queue_depth)
        self._publishers: dict[str, Any] = {}
        self._lock = threading.Lock()
        self.dropped = 0  # received frames lost to a full queue
        self.malformed = 0  # payloads that were not frames
        # Zenoh's own ring channel (bounded, drops the oldest) and a feeder thread, not a Python callback:
        # zenoh-python feeds a callback's thread from an unbounded queue, so a starved process queued
        # every frame (node/pubsub.py, Ring). Frames zenoh's ring drops are not counted.
        ring = zenoh.handlers.RingChannel(max(queue_depth, 1))
        self._subscriber = self._session.declare_subscriber(f"{self.key}/**", ring)
        self._feeder = start_feeder(
            self._subscriber.handler,
            lambda sample: self._on_sample(sample),  # looked up per sample (tests wrap it)
            self._count_malformed,
            f"can rx {self.channel}",
        )
        super().__init__(channel=channel, **kwargs)

    mismatched = 0  # frames whose CAN id is not the one of the key they came on: dropped

    def _count_malformed(self) -> None:
        self.malformed += 1

    def _on_sample(self, sample: Any) -> None:
        try:
            sender, msg = decode_frame(sample.payload.to_bytes(), self.channel, time.time())
        except ValueError:
            self.malformed += 1
            return
        if sender == self._sender and not self._own:
            return
        if str(sample.key_expr) != f"{self.key}/{msg.arbitration_id:x}":
            # the router's ACL allows a unit to put only the ids it sends, by key: a frame whose id is
            # not its key's would carry another node's id past that rule
            self.mismatched += 1
            return
        try:
            self._queue.put_nowait(msg)
        except queue.Full:
            self.dropped += 1

    def _publisher(self, key: str) -> Any:
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                z = self._zenoh
                pub = self._session.declare_publisher(
                    key,
                    congestion_control=z.CongestionControl.BLOCK,
                    priority=z.Priority.REAL_TIME,
                    express=True,
                )
                self._publishers[key] = pub
            return pub

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        key = f"{self.key}/{msg.arbitration_id:x}"
        self._publisher(key).put(encode_frame(msg, self._sender, time.time()))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            return self._queue.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self._subscriber.undeclare()  # closes the ring channel: the feeder ends
        self._feeder.join(1.0)
        for pub in self._publishers.values():
            pub.undeclare()
        if self._owns_session:
            self._session.close()

    @staticmethod
    def _detect_available_configs() -> list[dict[str, Any]]:
        return []
