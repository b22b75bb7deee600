"""Decimation per stream: log every Nth message of a stream (per sensor), and count what was skipped.

One full frame (262k points + images) costs about 1.4 ms to log and 4.4 MiB on disk, so full rate is a
choice, not the default. Pure module.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping


class Decimator:
    """`take(stream, sensor)` is True for the 1st, (N+1)th, (2N+1)th ... message of that stream/sensor."""

    def __init__(self, every_nth: Mapping[str, int], default: int = 1) -> None:
        bad = {k: v for k, v in every_nth.items() if int(v) < 1}
        if bad or default < 1:
            raise ValueError(f"decimation factors must be >= 1, got {bad or default}")
        self.every_nth = dict(every_nth)
        self.default = default
        self.seen: Counter[tuple[str, str]] = Counter()
        self.skipped: Counter[str] = Counter()

    def take(self, stream: str, sensor: str = "") -> bool:
        n = self.every_nth.get(stream, self.default)
        index = self.seen[(stream, sensor)]
        self.seen[(stream, sensor)] += 1
        if index % n == 0:
            return True
        self.skipped[stream] += 1
        return False
