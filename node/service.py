"""The service base and `run_service`: what every forksense process shares (see node/runtime.py for a
service's shape).

`run_service()` parses the service options (node/options.py), validates the config (one-line error, exit
2), logs the effective config, opens the Zenoh session, declares a liveliness token, publishes Health at
1 Hz (each counter with its declared kind, forksense/contracts/counters.py), turns SIGINT/SIGTERM into a
clean shutdown that closes the session, and calls the service's body.
"""

from __future__ import annotations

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

from forksense.config import ConfigError, ServiceSettings, load
from forksense.contracts import topics
from forksense.contracts.codec import PayloadError
from forksense.contracts.counters import RUNTIME, UNSPECIFIED, CounterTable
from forksense.contracts.messages import Health, now_ns
from node.health import RateLimitedLog, StageTimer
from node.heap import heap_line, tune_heap
from node.options import overrides_from, parse_args
from node.pubsub import Publisher, ShmOut, Subscriber
from node.session import open_session

S = TypeVar("S", bound=ServiceSettings)
log = logging.getLogger("forksense")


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
        self._undeclared: set[str] = set()
        self.ratelog = RateLimitedLog()
        self.status = "starting"  # one line for Health; services keep it current
        self.ok = True  # a service sets it False while degraded (e.g. a silent sensor)
        self._stop = threading.Event()
        self._stage_ms: deque[float] = deque(maxlen=512)
        self._pubs: list[Publisher] = []
        self._subs: list[Subscriber] = []
        self._closers: list[Callable[[], None]] = []
        self._t0 = time.monotonic()
        self.session: zenoh.Session | None = None
        self._shm: ShmOut | bool | None = None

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
    def shm(self) -> ShmOut | None:
        """This service's shared-memory pool for large payloads (made on first use), or None when off."""
        z = self.settings.zenoh
        if self._shm is None and z.shm_enabled and z.shm_publish_pool_mib > 0:
            try:
                self._shm = ShmOut(z.shm_publish_pool_mib << 20)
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
    def stage(self, name: str = "") -> Iterator[StageTimer]:
        timer = StageTimer()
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
            if kind == UNSPECIFIED and k not in self._undeclared:  # a programming error: said once
                self._undeclared.add(k)
                log.warning("counter %r is not declared in this service's table (shown as a drop)", k)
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
    args = parse_args(name, argv)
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
