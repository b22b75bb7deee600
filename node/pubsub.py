"""Publishers and subscribers of the node runtime: QoS from the stream table, shared-memory hand-over of
large payloads, latest-wins rings fed by a thread of their own, decoding with counted errors.

A Service (node/service.py) makes them (`svc.publisher`, `svc.subscriber`, `svc.tap`); each keeps a
StreamMeter (node/health.py) that goes into the service's Health.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import zenoh
from google.protobuf.message import Message

from forksense.contracts import topics
from forksense.contracts.codec import PayloadError, Split, decode, encode, message_of
from forksense.contracts.messages import now_ns
from node.health import StreamMeter
from node.session import start_feeder

if TYPE_CHECKING:
    from node.service import Service

_CONGESTION = {
    topics.Qos.LATEST: zenoh.CongestionControl.DROP,
    topics.Qos.BLOCK: zenoh.CongestionControl.BLOCK,
    topics.Qos.BEST_EFFORT: zenoh.CongestionControl.DROP,
}
_PRIORITY = {
    topics.Qos.LATEST: zenoh.Priority.DATA,
    topics.Qos.BLOCK: zenoh.Priority.REAL_TIME,
    topics.Qos.BEST_EFFORT: zenoh.Priority.DATA_LOW,
}


class Publisher:
    def __init__(self, svc: Service, stream: topics.Stream, key: str) -> None:
        self.stream, self.key, self._svc = stream, key, svc
        self._pub = svc.session.declare_publisher(
            key,
            congestion_control=_CONGESTION[stream.qos],
            priority=_PRIORITY[stream.qos],
            express=stream.qos is topics.Qos.BLOCK,
        )
        self.meter = StreamMeter(key)
        self._seq = 0
        self._shm = svc.shm if stream.shm else None

    def put(self, msg: Message | Split) -> None:
        """Publish a message, or a `codec.Split` (its arrays travel in the payload's tail)."""
        if not isinstance(message_of(msg), self.stream.message):
            name = type(message_of(msg)).__name__
            raise TypeError(f"{self.key} carries {self.stream.message.__name__}, not {name}")
        self._seq += 1
        h = msg.header
        h.seq, h.source, h.publish_ns = self._seq, self._svc.service_id, now_ns()
        payload = encode(msg)
        shm = self._shm.buffer(payload) if self._shm is not None else None
        if shm is None and self._shm is not None and len(payload) >= ShmOut.MIN_BYTES:
            self._svc.count(f"shm_fallback:{self.stream.name}")
        self._pub.put(shm if shm is not None else payload)
        self.meter.message(None, h.publish_ns)

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._pub.undeclare()


class ShmOut:
    """Shared-memory hand-over of large payloads (the table's `shm` streams).

    The encoded payload is copied once into a buffer of the service's own shared-memory pool and
    Zenoh passes a reference to subscribers on this host (to others it sends the bytes). Without this,
    Zenoh copies a bytes payload twice: into its own buffer, then into its transport's shared memory.
    A full pool is not an error: that message goes as bytes, counted as `shm_fallback:<stream>`.
    """

    MIN_BYTES = 64 << 10  # smaller payloads are cheaper to copy than to allocate shared memory for

    def __init__(self, pool_bytes: int) -> None:
        from zenoh import shm

        self._provider = shm.ShmProvider.default_backend(pool_bytes)
        self._policy = shm.GarbageCollect()  # reclaim buffers subscribers have released, never block

    def buffer(self, payload: bytes) -> zenoh.ZBytes | None:
        if len(payload) < self.MIN_BYTES:
            return None
        try:
            buf = self._provider.alloc(len(payload), self._policy)
        except zenoh.ZError:
            return None
        buf[0 : len(payload)] = payload
        return zenoh.ZBytes(buf)


class Ring:
    """Latest-wins buffer of raw samples, fed from a Zenoh ring channel by a thread of its own.

    Zenoh keeps the newest `depth` samples in its own ring channel (zenoh.handlers.RingChannel: bounded,
    drops the oldest, no GIL needed to fill it); the feeder thread waits on it without the GIL and
    moves each sample into this deque, where the consumer waits with a timeout and several rings can
    share one wake event. At most 2 x depth + 1 samples are held however far behind the consumer or
    the feeder falls. Not a Python callback: zenoh-python runs one on a thread of its own fed by an
    unbounded channel (its default, `indirect=True`), so a process starved of CPU queued every sample
    until it caught up (measured: 200 x 1 MiB put while the callback was blocked, all 200 delivered
    afterwards, +204 MiB; the recorder at nice 19 grew by hundreds of MB in a 2 x 10 Hz soak).
    """

    def __init__(self, depth: int, wake: threading.Event | None = None) -> None:
        self._q: deque[zenoh.Sample] = deque(maxlen=depth)
        # when each held sample arrived (the meter's rate: a consumer that drains its ring in bursts after
        # a long model run would otherwise see hundreds of Hz between two samples taken 2 ms apart)
        self._t: deque[int] = deque(maxlen=depth)
        self.arrival_ns = 0  # of the sample pop() returned last
        self._cv = threading.Condition()
        self._wake = wake  # shared by several rings: one consumer waits for any of them
        self._feeder: threading.Thread | None = None

    def feed_from(self, handler: Any, name: str, on_error: Callable[[], None] = lambda: None) -> None:
        """Start the feeder on a subscriber's ring channel handler (bus.start_feeder); it ends when that
        is undeclared. A receive that fails otherwise is `on_error` (counted) and the feeder goes on."""
        self._feeder = start_feeder(handler, self.push, on_error, f"feed {name}")

    def join(self, timeout_s: float) -> None:
        if self._feeder is not None:
            self._feeder.join(timeout_s)

    def push(self, sample: zenoh.Sample) -> None:
        with self._cv:
            self._q.append(sample)
            self._t.append(now_ns())
            self._cv.notify()
        if self._wake is not None:
            self._wake.set()

    def pop(self, timeout_s: float) -> zenoh.Sample | None:
        with self._cv:
            if not self._q and timeout_s > 0:
                self._cv.wait(timeout_s)
            if not self._q:
                return None
            self.arrival_ns = self._t.popleft() if self._t else now_ns()
            return self._q.popleft()


class Subscriber:
    """A latest-wins ring of the table's depth; decodes with counted errors; `recv` honours stop."""

    def __init__(
        self,
        svc: Service,
        message: type[Message] | None,
        key: str,
        depth: int,
        name: str,
        on_error: Callable[[str, bytes, PayloadError], None] | None = None,
        admit: Callable[[str], bool] | None = None,
        wake: threading.Event | None = None,
    ) -> None:
        self._svc, self._message, self.key, self.name = svc, message, key, name
        self._on_error, self._admit = on_error, admit
        self._ring = Ring(depth, wake)
        self.meter = StreamMeter(key)
        self._sub = svc.session.declare_subscriber(key, zenoh.handlers.RingChannel(depth))
        self._ring.feed_from(self._sub.handler, key, self._feed_error)
        self.last_key = ""

    def _feed_error(self) -> None:
        self.meter.error()
        self._svc.count(f"receive_error:{self.name}")

    def poll(self) -> Message | Split | None:
        """The next decoded message if one is waiting, else None (never blocks)."""
        return self.recv(timeout_s=0.0)

    def recv(self, timeout_s: float = 0.5) -> Message | Split | None:
        """The next decoded message, waiting up to timeout_s; None on timeout or when stopping."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            sample = self._ring.pop(min(max(left, 0.0), 0.05))
            if sample is not None:
                msg = self._decode(sample)
                if msg is not None:
                    return msg
                continue
            if left <= 0 or not self._svc.running:
                return None

    def _decode(self, sample: zenoh.Sample) -> Message | Split | None:
        t = now_ns()
        key = str(sample.key_expr)
        message = self._message
        if message is None:
            hit = topics.match(key)
            message = hit[0].message if hit else None
        if message is None:
            self.meter.error()
            self._svc.count(f"unknown_key:{self.name}")
            return None
        if self._admit is not None and not self._admit(key):
            return None  # the consumer does not want this one: not copied, not decoded (it counts it)
        payload = sample.payload.to_bytes()
        try:
            msg = decode(message, payload)
        except PayloadError as exc:
            self.meter.error()
            self._svc.count(f"malformed:{self.name}")
            self._svc.ratelog.warning(self.name, f"dropped a malformed message on {key}: {exc}")
            if self._on_error is not None:
                self._on_error(key, payload, exc)
            return None
        self.last_key = key
        self.meter.message(msg.header, t, self._ring.arrival_ns or t)
        return msg

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._sub.undeclare()  # closes the ring channel: its feeder thread ends
        self._ring.join(1.0)
