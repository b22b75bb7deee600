"""What a service measures for its Health: per-stream meters, its own stage time, rate-limited warnings.

`StreamMeter` keeps rate, age, latency and loss (from the publishers' sequence numbers) of one stream as
one service sees it; `StageTimer` is one stage's start and end (Service.stage); `RateLimitedLog` logs a
repeated warning at most once a period per topic. Service.health() (node/service.py) reads them.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

import numpy as np

from forksense.contracts.messages import Header, StreamStats, now_ns

log = logging.getLogger("forksense")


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

    def message(self, header: Header | None, t_ns: int, arrival_ns: int | None = None) -> None:
        """One message taken at t_ns (latency: t_ns - stamp) that arrived at arrival_ns (rate)."""
        with self._lock:
            self.received += 1
            self._arrivals.append(t_ns if arrival_ns is None else arrival_ns)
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


class RateLimitedLog:
    """One warning per topic per period: a flood of bad messages gives one line a second."""

    def __init__(self, period_s: float = 1.0) -> None:
        self._last: dict[str, float] = {}
        self._period = period_s

    def warning(self, topic: str, msg: str) -> None:
        t = time.monotonic()
        if t - self._last.get(topic, -1e9) >= self._period:
            self._last[topic] = t
            log.warning(msg)


class StageTimer:
    """One stage's wall-clock start and end (ns), filled by Service.stage."""

    def __init__(self) -> None:
        self.start_ns = now_ns()
        self.end_ns = 0
