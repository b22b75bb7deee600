"""Pairing recorded scans with their ground truth, and shifting replayed stamps. Pure (numpy only).

`forksense record` receives each simulated scan and, a moment later, its GroundTruth with the same
stamp. TruthMatcher holds at most one scan per sensor until its truth arrives or the sensor's next scan
shows that none will, so every scan is written exactly once, labelled when truth was there.
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict

import numpy as np

from forksense.lidar.scan import RawScan

Truth = tuple[np.ndarray, np.ndarray | None]  # labels uint8 H x W, instances uint16 H x W


class TruthMatcher:
    def __init__(self, keep_truths: int = 8) -> None:
        self._pending: dict[str, RawScan] = {}
        self._truths: dict[str, OrderedDict[int, Truth]] = {}
        self._keep = keep_truths
        self.labelled = 0
        self.unlabelled = 0

    def _labelled(self, scan: RawScan, truth: Truth) -> RawScan:
        self.labelled += 1
        labels, instances = truth
        return dataclasses.replace(
            scan, labels=np.array(labels), instances=None if instances is None else np.array(instances)
        )

    def _unlabelled(self, scan: RawScan) -> RawScan:
        self.unlabelled += 1
        return scan

    def scan(self, scan: RawScan) -> list[RawScan]:
        """Scans ready to write now (the sensor's previous one if its truth never came, or this one)."""
        ready = []
        previous = self._pending.pop(scan.sensor, None)
        if previous is not None:
            ready.append(self._unlabelled(previous))
        truth = self._truths.get(scan.sensor, {}).pop(scan.stamp_ns, None)
        if truth is not None or scan.labels is not None:
            ready.append(self._labelled(scan, truth) if truth is not None else scan)
        else:
            self._pending[scan.sensor] = scan
        return ready

    def truth(self, sensor: str, stamp_ns: int, truth: Truth) -> list[RawScan]:
        pending = self._pending.get(sensor)
        if pending is not None and pending.stamp_ns == stamp_ns:
            del self._pending[sensor]
            return [self._labelled(pending, truth)]
        kept = self._truths.setdefault(sensor, OrderedDict())
        kept[stamp_ns] = truth  # truth before its scan (possible across two subscriptions)
        while len(kept) > self._keep:
            kept.popitem(last=False)
        return []

    def flush(self) -> list[RawScan]:
        ready = [self._unlabelled(s) for s in self._pending.values()]
        self._pending.clear()
        return ready


class StampShift:
    """Moves replayed stamps by one offset (first scan -> now), so the sensors keep their relative timing
    and a looped replay keeps going forward in time."""

    def __init__(self) -> None:
        self.offset_ns: int | None = None
        self._last_out_ns = 0

    def restart(self) -> None:
        self.offset_ns = None

    def __call__(self, scan: RawScan, now_ns: int) -> RawScan:
        if self.offset_ns is None:
            self.offset_ns = max(now_ns, self._last_out_ns + 1) - int(scan.stamp_ns)
        shifted = int(scan.stamp_ns) + self.offset_ns
        self._last_out_ns = max(self._last_out_ns, shifted)
        columns = (scan.column_timestamp_ns.astype(np.int64) + self.offset_ns).astype(np.uint64)
        return dataclasses.replace(scan, stamp_ns=shifted, column_timestamp_ns=columns)
