"""Pairs both sensors' Frames by capture time into one inference batch (pure: no Zenoh, no protobuf).

The inference service feeds every decoded Frame (10 Hz per sensor) into a `Pairer` and asks it, after
each arrival and at each timeout it returns, whether a batch is ready. Rules:

- at most one pending frame per sensor: a newer frame replaces the pending one (latest wins), so the
  queue never grows; every frame that is dropped is counted by reason (`skip_*` counters);
- frames of all sensors whose capture stamps lie within `tolerance_ms` of the oldest pending one form
  one full batch;
- a sensor whose partner is late beyond `deadline_ms`, or whose partner's frame for that instant is
  already gone, runs alone: a partial batch that names the missing sensors (`partial_*` counters). The
  deadline is measured on the local monotonic clock (so sensor clock jumps cannot stall it) from the
  moment the sensor began waiting: the arrival of its oldest frame that no batch has taken yet, not that
  of the newest one that superseded it;
- no sensor starves: a frame whose sensor has waited beyond `deadline_ms` joins the next partial batch
  even though its stamp is of another instant (reason "unaligned", `overdue_<sensor>` counters). Without
  this rule, sensors whose capture phases differ by more than `tolerance_ms` never pair, and while the
  model is slower than the scan period the sensor whose latest frame is the newer one at the end of each
  batch loses to the other every time: its waiting frame is superseded before it runs (in the CPU demo
  one sensor's segmentation would go 7 s old while the other's came every 0.5 s);
- stamps: an equal stamp is a duplicate, an older one out of order (both skipped), unless it is older
  by more than `clock_jump_ms`: then the sensor's clock jumped back (PTP re-sync, sensor restart) and
  its history is reset instead of rejecting every later frame.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Generic, TypeVar

from pydantic import BaseModel, ConfigDict, Field, model_validator

T = TypeVar("T")

MS = 1_000_000  # ns per ms


class PairingConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    sensors: tuple[str, ...] = ("front", "rear_down")
    tolerance_ms: float = Field(50.0, ge=0)  # capture stamps this close belong to one instant
    deadline_ms: float = Field(50.0, ge=0)  # how long a frame waits for its partner after arrival
    clock_jump_ms: float = Field(1000.0, gt=0)  # a stamp this much older than the last is a clock jump

    @model_validator(mode="after")
    def _check(self) -> PairingConfig:
        if not self.sensors or len(set(self.sensors)) != len(self.sensors):
            raise ValueError(f"sensors must be a non-empty list of distinct ids, got {list(self.sensors)}")
        return self


@dataclass(frozen=True)
class Pending(Generic[T]):
    sensor: str
    stamp_ns: int  # capture time from the Frame header (sensor clock)
    arrival_ns: int  # local monotonic time when it was received
    item: T


@dataclass(frozen=True)
class Batch(Generic[T]):
    frames: tuple[Pending[T], ...]  # in the config's sensor order
    missing: tuple[str, ...]  # sensors absent from this batch (late or missing)
    reason: str  # "paired", "deadline", "unpaired" or "unaligned" (overdue frames of other instants joined)

    @property
    def partial(self) -> bool:
        """Not one instant of every sensor: some are missing, or their frames are of another instant."""
        return self.reason != "paired"

    @property
    def sensors(self) -> tuple[str, ...]:
        return tuple(f.sensor for f in self.frames)


class Pairer(Generic[T]):
    """Latest-wins pairing of N sensors' frames; `offer` them, then `poll` for a ready batch."""

    def __init__(self, config: PairingConfig) -> None:
        self.config = config
        self.counters: Counter[str] = Counter()
        self._pending: dict[str, Pending[T]] = {}
        self._last_stamp: dict[str, int] = {}  # newest stamp accepted per sensor
        self._last_used: dict[str, int] = {}  # newest stamp that went into a batch per sensor
        self._waiting_since: dict[str, int] = {}  # per pending sensor: arrival of its oldest unserved frame
        self._tol_ns = int(config.tolerance_ms * MS)
        self._deadline_ns = int(config.deadline_ms * MS)
        self._jump_ns = int(config.clock_jump_ms * MS)

    @property
    def pending(self) -> int:
        return len(self._pending)

    def offer(self, sensor: str, stamp_ns: int, arrival_ns: int, item: T) -> bool:
        """Take one frame; False (and a counted skip) when it is unknown, a duplicate or out of order."""
        if sensor not in self.config.sensors:
            self.counters["skip_unknown_sensor"] += 1
            return False
        last = self._last_stamp.get(sensor)
        if last is not None and stamp_ns <= last:
            if last - stamp_ns <= self._jump_ns:
                self.counters["skip_duplicate" if stamp_ns == last else "skip_out_of_order"] += 1
                return False
            self.counters["clock_jump"] += 1  # accept it: the sensor's clock went back
            self._last_used.pop(sensor, None)
        if sensor in self._pending:
            self.counters["skip_superseded"] += 1
        else:
            self._waiting_since[sensor] = arrival_ns
        self._pending[sensor] = Pending(sensor, stamp_ns, arrival_ns, item)
        self._last_stamp[sensor] = stamp_ns
        return True

    def poll(self, now_ns: int) -> Batch[T] | None:
        """The next ready batch, or None while the oldest pending frame may still get its partner."""
        if not self._pending:
            return None
        oldest = min(self._pending.values(), key=lambda p: p.stamp_ns)
        group = [p for p in self._pending.values() if abs(p.stamp_ns - oldest.stamp_ns) <= self._tol_ns]
        members = {p.sensor for p in group}
        missing = tuple(s for s in self.config.sensors if s not in members)
        if not missing:
            return self._emit(group, missing, "paired")
        if all(self._partner_gone(s, oldest.stamp_ns) for s in missing):
            reason = "unpaired"
        elif now_ns - min(self._waiting_since[p.sensor] for p in group) >= self._deadline_ns:
            reason = "deadline"
        else:
            return None
        overdue = [p for s in missing if (p := self._pending.get(s)) is not None and self._overdue(s, now_ns)]
        if overdue:
            for p in overdue:
                self.counters[f"overdue_{p.sensor}"] += 1
            group += overdue
            missing = tuple(s for s in missing if s not in {p.sensor for p in overdue})
            reason = "unaligned"
        return self._emit(group, missing, reason)

    def wait_ns(self, now_ns: int) -> int | None:
        """How long the caller may block before `poll` must run again (None: until the next frame)."""
        if not self._pending:
            return None
        first = min(self._waiting_since.values())
        return max(0, first + self._deadline_ns - now_ns)

    def _overdue(self, sensor: str, now_ns: int) -> bool:
        return now_ns - self._waiting_since[sensor] >= self._deadline_ns

    def _partner_gone(self, sensor: str, stamp_ns: int) -> bool:
        # The partner for this instant can no longer come: the sensor already holds a newer frame
        # (beyond tolerance), or a frame at or after this instant already went into a batch.
        pending = self._pending.get(sensor)
        if pending is not None and pending.stamp_ns - stamp_ns > self._tol_ns:
            return True
        used = self._last_used.get(sensor)
        return used is not None and used >= stamp_ns - self._tol_ns

    def _emit(self, group: list[Pending[T]], missing: tuple[str, ...], reason: str) -> Batch[T]:
        order = {s: i for i, s in enumerate(self.config.sensors)}
        frames = tuple(sorted(group, key=lambda p: order[p.sensor]))
        for p in frames:
            del self._pending[p.sensor]
            del self._waiting_since[p.sensor]
            self._last_used[p.sensor] = p.stamp_ns
        self.counters["batches"] += 1
        self.counters["paired" if reason == "paired" else f"partial_{reason}"] += 1
        for s in missing:
            self.counters[f"missing_{s}"] += 1
        return Batch(frames, missing, reason)
