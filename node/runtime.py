"""The service runtime: what every forksense process shares.

A service is `main()` plus one loop. `run_service()` parses the command line (--config, --set,
--zenoh-connect/--zenoh-listen), validates the config (one-line error, exit 2), logs the effective config,
opens the Zenoh session, declares a liveliness token, publishes Health at 1 Hz, turns SIGINT/SIGTERM
into a clean shutdown that closes the session, and calls the service's body:

    def body(svc: Service, cfg: MySettings) -> None:
        scans = svc.subscriber("scan", sensor=cfg.sensor)        # ring channel, latest wins
        frames = svc.publisher("frame", sensor=cfg.sensor)       # QoS from the stream table
        while svc.running:
            scan = scans.recv(timeout_s=0.5)                     # None on timeout or stop
            if scan is None:
                continue
            with svc.stage("preprocess") as st:                 # own processing time -> Health
                frame = Frame(header=derive_header(scan.header, frame_id="vehicle"))
                ...
            stamp(frame.header, "preprocess", st.start_ns, st.end_ns)
            frames.put(frame)                                    # sets publish_ns, seq, source

    def main(argv=None) -> int:
        return run_service("preprocess", MySettings, body, argv, instance_field="sensor")

Malformed payloads never reach the body: they are counted (Health `errors`, counter
`malformed:<stream>`) and logged at most once a second per stream. Skipped messages (latest wins) are
counted from the publishers' sequence numbers.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import signal
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import numpy as np
import psutil
import zenoh
from google.protobuf.message import Message

from forksense.config import ConfigError, ServiceSettings, load, parse_override
from forksense.contracts import topics
from forksense.contracts.codec import PayloadError, Split, decode, encode, message_of
from forksense.contracts.counters import RUNTIME, UNSPECIFIED, CounterTable
from forksense.contracts.messages import Header, Health, StreamStats, now_ns
from forksense.contracts.messages import derive_header as derive_header  # re-exported for the services
from forksense.contracts.messages import stamp as stamp  # re-exported for the services
from node.heap import heap_line, tune_heap
from node.session import open_session, start_feeder

S = TypeVar("S", bound=ServiceSettings)
log = logging.getLogger("forksense")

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


class StreamMeter:
    """Rate, age, latency and loss of one stream as seen by one service."""

    def __init__(self, key: str, window: int = 512) -> None:
        self.key = key
        self.received = 0
        self.dropped = 0
        self.errors = 0
        self._arrivals: deque[int] = deque(maxlen=window)
        self._latency_ms: deque[float] = deque(maxlen=window)
        self._last_seq: dict[str, int] = {}
        self._lock = threading.Lock()

    def message(self, header: Header | None, t_ns: int) -> None:
        with self._lock:
            self.received += 1
            self._arrivals.append(t_ns)
            if header is None:
                return
            if header.stamp_ns > 0:
                self._latency_ms.append((t_ns - header.stamp_ns) / 1e6)
            last = self._last_seq.get(header.source)
            if last is not None and header.seq > last + 1:
                self.dropped += header.seq - last - 1
            self._last_seq[header.source] = header.seq

    def error(self) -> None:
        with self._lock:
            self.errors += 1

    def stats(self, t_ns: int) -> StreamStats:
        with self._lock:
            arrivals = [a for a in self._arrivals if t_ns - a < 5_000_000_000]
            lat = np.array(self._latency_ms) if self._latency_ms else None
            rate = (len(arrivals) - 1) / ((arrivals[-1] - arrivals[0]) / 1e9) if len(arrivals) > 1 else 0.0
            return StreamStats(
                key=self.key,
                rate_hz=rate,
                age_ms=(t_ns - self._arrivals[-1]) / 1e6 if self._arrivals else -1.0,
                latency_p50_ms=float(np.percentile(lat, 50)) if lat is not None else -1.0,
                latency_p99_ms=float(np.percentile(lat, 99)) if lat is not None else -1.0,
                received=self.received,
                dropped=self.dropped,
                errors=self.errors,
            )


class _RateLimitedLog:
    def __init__(self, period_s: float = 1.0) -> None:
        self._last: dict[str, float] = {}
        self._period = period_s

    def warning(self, topic: str, msg: str) -> None:
        t = time.monotonic()
        if t - self._last.get(topic, -1e9) >= self._period:
            self._last[topic] = t
            log.warning(msg)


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
        if shm is None and self._shm is not None and len(payload) >= _ShmOut.MIN_BYTES:
            self._svc.count(f"shm_fallback:{self.stream.name}")
        self._pub.put(shm if shm is not None else payload)
        self.meter.message(None, h.publish_ns)

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._pub.undeclare()


class _ShmOut:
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


class _Ring:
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
            self._cv.notify()
        if self._wake is not None:
            self._wake.set()

    def pop(self, timeout_s: float) -> zenoh.Sample | None:
        with self._cv:
            if not self._q and timeout_s > 0:
                self._cv.wait(timeout_s)
            return self._q.popleft() if self._q else None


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
        self._ring = _Ring(depth, wake)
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
        self.meter.message(msg.header, t)
        return msg

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._sub.undeclare()  # closes the ring channel: its feeder thread ends
        self._ring.join(1.0)


class _StageTimer:
    def __init__(self) -> None:
        self.start_ns = now_ns()
        self.end_ns = 0


class Service:
    def __init__(
        self,
        name: str,
        settings: ServiceSettings,
        instance: str | None = None,
        counters: CounterTable | None = None,
    ) -> None:
        self.name = name
        self.service_id = f"{name}_{instance}" if instance else name
        self.settings = settings
        self.vehicle = settings.vehicle
        self.counters: Counter[str] = Counter()
        self.counter_table = RUNTIME + counters if counters is not None else RUNTIME  # name -> kind
        self.ratelog = _RateLimitedLog()
        self.status = "starting"  # one line for Health; services keep it current
        self.ok = True  # a service sets it False while degraded (e.g. a silent sensor)
        self._stop = threading.Event()
        self._stage_ms: deque[float] = deque(maxlen=512)
        self._pubs: list[Publisher] = []
        self._subs: list[Subscriber] = []
        self._closers: list[Callable[[], None]] = []
        self._t0 = time.monotonic()
        self.session: zenoh.Session | None = None
        self._shm: _ShmOut | bool | None = None

    # -- lifecycle ---------------------------------------------------------------------------------
    def open(self) -> Service:
        tune_heap(self.settings.heap)  # before the first multi-megabyte buffer (node/heap.py)
        self.session = open_session(self.settings.zenoh)
        key = topics.stream("health").format(vehicle=self.vehicle, service=self.service_id)
        self._token = self.session.liveliness().declare_token(key)
        self._health = self.publisher("health", service=self.service_id)
        self._health_thread = threading.Thread(target=self._health_loop, name="health", daemon=True)
        self._health_thread.start()
        return self

    @property
    def shm(self) -> _ShmOut | None:
        """This service's shared-memory pool for large payloads (made on first use), or None when off."""
        z = self.settings.zenoh
        if self._shm is None and z.shm_enabled and z.shm_publish_pool_mib > 0:
            try:
                self._shm = _ShmOut(z.shm_publish_pool_mib << 20)
            except zenoh.ZError as exc:
                log.warning("no shared-memory pool (%s): large payloads go as bytes", exc)
                self._shm = False
        return self._shm or None

    @property
    def running(self) -> bool:
        return not self._stop.is_set()

    def stop(self, *_: Any) -> None:
        self._stop.set()

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to timeout_s; True if the service is stopping."""
        return self._stop.wait(timeout_s)

    def on_close(self, fn: Callable[[], None]) -> None:
        self._closers.append(fn)

    def close(self) -> None:
        self._stop.set()
        if getattr(self, "_health_thread", None):
            self._health_thread.join(timeout=2)
            with contextlib.suppress(Exception):  # the final counters, for whoever watches (not ok now)
                self.status = "stopped"
                self._health.put(self.health())
        for fn in reversed(self._closers):
            with contextlib.suppress(Exception):
                fn()
        for x in [*self._subs, *self._pubs]:
            x.close()
        if self.session is not None:
            with contextlib.suppress(zenoh.ZError):
                self._token.undeclare()
            self.session.close()
            self.session = None

    # -- streams -------------------------------------------------------------------------------------
    def key(self, stream_name: str, **fields: str) -> str:
        return topics.stream(stream_name).format(vehicle=self.vehicle, **fields)

    def publisher(self, stream_name: str, **fields: str) -> Publisher:
        s = topics.stream(stream_name)
        pub = Publisher(self, s, s.format(vehicle=self.vehicle, **fields))
        self._pubs.append(pub)
        return pub

    def subscriber(self, stream_name: str, depth: int | None = None, **fields: str) -> Subscriber:
        s = topics.stream(stream_name)
        values = {f: fields.get(f, "*") for f in s.fields if f != "vehicle"}
        sub = Subscriber(self, s.message, s.format(vehicle=self.vehicle, **values), depth or s.depth, s.name)
        self._subs.append(sub)
        return sub

    def watch_liveliness(self, stream_name: str, on_change: Callable[[str, bool], None]) -> None:
        """on_change(key, alive) for every liveliness token on the stream's keys of this vehicle: the
        tokens alive now first (history), then each one declared (True) or lost (False: the process
        ended, crashed or lost its session), on Zenoh's own thread, as soon as the router sees it."""
        key = topics.stream(stream_name).wildcard(self.vehicle)

        def changed(sample: zenoh.Sample) -> None:
            on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(key, changed, history=True)
        self._closers.append(sub.undeclare)

    def tap(
        self,
        key_expr: str,
        depth: int = 4,
        on_error: Callable[[str, bytes, PayloadError], None] | None = None,
        admit: Callable[[str], bool] | None = None,
        wake: threading.Event | None = None,
    ) -> Subscriber:
        """Subscribe to any key expression; each sample is decoded by the stream its key matches.

        `on_error(key, payload, error)` sees each payload that does not decode (after it is counted).
        `admit(key)`, where given, is asked first: False leaves the sample unread (no copy of its payload,
        no decode, not in the tap's meter), e.g. the recorder's decimation of multi-MB streams.
        `wake`, where given, is set whenever a sample arrives: one event for several taps lets a consumer
        sleep until any of them has something (Event.clear, poll them all, Event.wait) instead of polling.
        """
        sub = Subscriber(self, None, key_expr, depth, key_expr, on_error, admit, wake)
        self._subs.append(sub)
        return sub

    def queryable(self, key: str, reply: Callable[[], bytes | None]) -> None:
        def handler(query: zenoh.Query) -> None:
            payload = reply()
            if payload is not None:
                query.reply(key, payload)

        q = self.session.declare_queryable(key, handler)
        self._closers.append(q.undeclare)

    def query(self, key: str, timeout_s: float = 2.0) -> bytes | None:
        for reply in self.session.get(key, timeout=timeout_s):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
        return None

    # -- accounting ----------------------------------------------------------------------------------
    def count(self, name: str, n: int = 1) -> None:
        self.counters[name] += n

    def declare(self, counters: CounterTable) -> None:
        """Add counters to this service's table (their kinds go out in Health)."""
        self.counter_table = self.counter_table + counters

    @contextlib.contextmanager
    def stage(self, name: str = "") -> Iterator[_StageTimer]:
        timer = _StageTimer()
        try:
            yield timer
        finally:
            timer.end_ns = now_ns()
            self._stage_ms.append((timer.end_ns - timer.start_ns) / 1e6)

    def health(self) -> Health:
        t = now_ns()
        stage = np.array(self._stage_ms) if self._stage_ms else None
        h = Health(
            service=self.service_id,
            uptime_ms=int((time.monotonic() - self._t0) * 1000),
            inputs=[s.meter.stats(t) for s in self._subs],
            outputs=[p.meter.stats(t) for p in self._pubs if p.stream.name != "health"],
            stage_p50_ms=float(np.percentile(stage, 50)) if stage is not None else -1.0,
            stage_p99_ms=float(np.percentile(stage, 99)) if stage is not None else -1.0,
            rss_bytes=psutil.Process().memory_info().rss,
            ok=self.running and self.ok,
            status=self.status,
        )
        h.header.stamp_ns, h.header.valid, h.header.frame_id = t, True, ""
        for k, v in self.counters.items():
            h.counters[k] = v
            kind = self.counter_table.kind(k)
            h.counter_kinds[k] = kind
            if kind == UNSPECIFIED:  # a programming error, shown as a drop: never hidden
                self.ratelog.warning(f"undeclared:{k}", f"counter {k!r} is not declared (counted as a drop)")
        return h

    def _health_loop(self) -> None:
        period = self.settings.health_period_ms / 1000
        every = self.settings.heap.report_every_s
        next_heap = time.monotonic() + every
        while not self._stop.wait(period):
            with contextlib.suppress(Exception):
                self._health.put(self.health())
            if every and time.monotonic() >= next_heap:  # where a soak's memory goes (memory.py)
                next_heap = time.monotonic() + every
                with contextlib.suppress(Exception):  # a probe; it must never end the Health thread
                    log.info("%s", heap_line())


def _parse_args(name: str, argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=f"forksense-{name}", description=f"forksense {name} service")
    p.add_argument("--config", help="YAML config file (see deploy/config/)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key (dotted; VALUE parsed as YAML)",
    )
    p.add_argument("--zenoh-connect", action="append", help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--zenoh-listen", action="append", help="Zenoh endpoint to listen on (repeatable)")
    return p.parse_args(argv)


def overrides_from(args: argparse.Namespace) -> dict[str, Any]:
    """--set KEY=VALUE items (a malformed one is a one-line ConfigError) and the --zenoh-* endpoints."""
    out: dict[str, Any] = dict(parse_override(item) for item in args.set)
    if args.zenoh_connect:
        out["zenoh.connect"] = args.zenoh_connect
    if args.zenoh_listen:
        out["zenoh.listen"] = args.zenoh_listen
    return out


def setup_logging(level: str, tag: str) -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format=f"%(asctime)s %(levelname).1s [{tag}] %(message)s",
        stream=sys.stderr,
        force=True,
    )


def run_service(
    name: str,
    settings_model: type[S],
    body: Callable[[Service, S], None],
    argv: list[str] | None = None,
    instance_field: str | None = None,
    counters: CounterTable | None = None,
) -> int:
    args = _parse_args(name, argv)
    try:
        cfg = load(settings_model, args.config, overrides_from(args))
    except ConfigError as exc:
        print(f"forksense {name}: {exc}", file=sys.stderr)
        return 2
    instance = getattr(cfg, instance_field) if instance_field else None
    svc = Service(name, cfg, instance, counters)
    setup_logging(cfg.log_level, svc.service_id)
    log.info("effective config: %s", json.dumps(cfg.model_dump(mode="json"), sort_keys=True))
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, svc.stop)
    try:
        svc.open()
        svc.status = "running"
        body(svc, cfg)
        return 0
    except ConfigError as exc:
        log.error("%s", exc)
        return 2
    except Exception:
        log.exception("service %s failed", svc.service_id)
        return 1
    finally:
        svc.close()
        log.info("stopped (pid %d)", os.getpid())
