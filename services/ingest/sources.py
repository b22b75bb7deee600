"""Scan sources behind one interface: a live Ouster sensor, a pcap/OSF recording, a SemanticKITTI
folder, the built-in yard simulator.

    source = open_scan_source(cfg.source, sensor="front", clock=Clock(svc.wait))
    while running:
        scan = source.next_scan()     # RawScan, or None when nothing came (live timeout); never hangs
        ...                           # raises EndOfSource when a finite source without loop is done

Recorded and synthetic sources are paced by their own stamps (times `rate`); their stamps are moved to
the wall clock of publication (`restamp`) so that downstream staleness checks see live data. No Zenoh.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Literal, Protocol

import numpy as np
from pydantic import Field

from forksense.config import StrictModel
from forksense.lidar.mounts import DEFAULT_MOUNTS_FILE
from forksense.lidar.scan import RawScan

Pose = tuple[float, float, float]  # x_m, y_m, yaw_rad in the yard


class EndOfSource(Exception):
    """A finite source (recording, dataset) without `loop` has delivered its last scan."""


# ---------------------------------------------------------------------------------------------------------
# Config


class OusterLiveSource(StrictModel):
    kind: Literal["ouster"] = "ouster"
    host: str = "127.0.0.1"
    lidar_port: int = Field(7502, ge=1, le=65535)
    imu_port: int = Field(7503, ge=1, le=65535)
    metadata_path: str  # the sensor's metadata JSON (the sensor is never reconfigured from here)
    timeout_ms: int = Field(300, gt=0)  # no complete frame within this: report, publish nothing


class RecordingSource(StrictModel):
    kind: Literal["recording"] = "recording"
    path: str  # .pcap (JSON beside it or metadata_path) or .osf
    metadata_path: str | None = None
    sensor_index: int = Field(0, ge=0)  # which sensor of a multi-sensor recording
    rate: float = Field(1.0, ge=0.0)  # 1 = real time by the recording's stamps, 0 = as fast as possible
    loop: bool = False
    restamp: bool = True


class KittiSource(StrictModel):
    kind: Literal["kitti"] = "kitti"
    root: str
    sequence: int | None = None  # None: every sequence in order
    label_map: str | None = None
    rate: float = Field(1.0, ge=0.0)
    loop: bool = False


class SimSource(StrictModel):
    kind: Literal["sim"] = "sim"
    seed: int = 0
    scenario_path: str | None = None
    columns: Literal[512, 1024, 2048] = 2048
    rows: Literal[32, 64, 128] = 128
    metadata_path: str | None = None
    backend: Literal["embree", "numpy"] = "embree"
    # Returns of the truck's own body (deploy/config/self_mask.yaml, labelled forklift). Off for the live
    # demo until the safety stage drops self-mask points; training data (`forksense sim generate`) has them.
    ego_returns: bool = False
    period_ms: float = Field(100.0, gt=0.0)
    mounts_file: Path = DEFAULT_MOUNTS_FILE  # the one file of extrinsics (relative: from the repo root)
    # Capture on the clock's period grid, as Ouster sensors phase-locked to PTP time do: simulated
    # sensors of one period then capture together and pair in one batch, whenever each process started.
    phase_lock: bool = True
    # Origin of the scenario's clock (capture stamps, ns). The demo sets one for all simulated sensors of
    # a run, so that they see the yard at the same instant and a restarted ingest goes on where the
    # scenario is. None: this source's first capture.
    epoch_ns: int | None = Field(None, ge=0)


SourceSettings = Annotated[
    OusterLiveSource | RecordingSource | KittiSource | SimSource, Field(discriminator="kind")
]


# ---------------------------------------------------------------------------------------------------------
# Pacing


class Clock:
    """Wall clock and an interruptible sleep (the service's stop-aware wait), injectable for tests."""

    def __init__(
        self, sleep_s: Callable[[float], object] = time.sleep, now_ns: Callable[[], int] = time.time_ns
    ):
        self.sleep_s, self.now_ns = sleep_s, now_ns


class Pacer:
    """Releases stamped items at `rate` times their original pace; rate 0 = no waiting.

    `loop(gap_ns)` at a loop point: the next pass's first item is due `gap_ns` (one frame period, over
    `rate`) after the last item released, so a looped recording keeps its rate across the seam instead
    of releasing its first frame at once (a one-frame recording would otherwise play flat out).
    """

    def __init__(self, clock: Clock, rate: float) -> None:
        self.clock, self.rate = clock, rate
        self._anchor: tuple[int, int] | None = None  # (wall ns, stamp ns) of the first item
        self._last_due: int | None = None  # wall ns at which the last item was due
        self._carry: int | None = None  # wall ns the first item after a loop point is due

    def reset(self) -> None:
        self._anchor, self._carry = None, None

    def loop(self, gap_ns: int) -> None:
        self._anchor = None
        if self._last_due is not None and self.rate > 0:
            self._carry = self._last_due + int(gap_ns / self.rate)

    def wait(self, stamp_ns: int) -> None:
        now = self.clock.now_ns()
        if self.rate <= 0:
            self._anchor = (now, stamp_ns)
            return
        if self._anchor is None:
            self._anchor = (self._carry if self._carry is not None else now, stamp_ns)
            self._carry = None
        wall0, stamp0 = self._anchor
        due = int(wall0 + (stamp_ns - stamp0) / self.rate)
        if due < now - 1e9:  # more than a second behind (or stamps went back): start again from here
            self._anchor, due = (now, stamp_ns), now
        elif due > now:
            self.clock.sleep_s((due - now) / 1e9)
        self._last_due = due


def restamp(scan: RawScan, stamp_ns: int) -> RawScan:
    """The scan moved in time so its first column is at stamp_ns (column spacing kept)."""
    shift = np.int64(stamp_ns) - np.int64(scan.stamp_ns)
    columns = (scan.column_timestamp_ns.astype(np.int64) + shift).astype(np.uint64)
    return dataclasses.replace(scan, stamp_ns=int(stamp_ns), column_timestamp_ns=columns)


# ---------------------------------------------------------------------------------------------------------
# Sources


class ScanSource(Protocol):
    sensor: str
    metadata_json: str  # served on .../info; "" when the source has none (point clouds)
    skipped: int  # frames the source dropped: incomplete (packets lost) or rendered too late (sim)

    def next_scan(self) -> RawScan | None: ...

    def close(self) -> None: ...


class _Live:
    def __init__(self, cfg: OusterLiveSource, sensor: str) -> None:
        from forksense.lidar import ouster_io

        meta = Path(cfg.metadata_path).read_text()
        self.sensor = sensor
        self._live = ouster_io.open_live(
            cfg.host, cfg.lidar_port, cfg.imu_port, meta, cfg.timeout_ms / 1000, sensor
        )
        self.metadata_json = self._live.metadata_json

    @property
    def timeouts(self) -> int:
        return self._live.timeouts

    @property
    def skipped(self) -> int:
        return self._live.incomplete_frames

    def next_scan(self) -> RawScan | None:
        return self._live.read()

    def close(self) -> None:
        self._live.close()


class _Recording:
    def __init__(self, cfg: RecordingSource, sensor: str, clock: Clock) -> None:
        from forksense.lidar import ouster_io

        self._ouster_io = ouster_io
        self.cfg, self.sensor, self.clock = cfg, sensor, clock
        self._pacer = Pacer(clock, cfg.rate)
        self._rec = None
        self._scans = self._open()
        if cfg.sensor_index >= len(self._rec.metadata_json):
            raise ouster_io.RecordingError(f"{cfg.path}: has no sensor index {cfg.sensor_index}")
        self.metadata_json = self._rec.metadata_json[cfg.sensor_index]
        self._skipped_before = 0  # incomplete frames of earlier loops
        self._period_ns = ouster_io.frame_period_ns(self.metadata_json)  # the gap at a loop point

    @property
    def skipped(self) -> int:
        return self._skipped_before + self._rec.incomplete_frames

    def _open(self) -> Iterator:
        meta = self.cfg.metadata_path
        self._rec = self._ouster_io.open_recording(self.cfg.path, meta=meta, sensor_names=None)
        return (scan for index, scan in self._rec if index == self.cfg.sensor_index)

    def next_scan(self) -> RawScan | None:
        scan = next(self._scans, None)
        if scan is None:
            if not self.cfg.loop:
                raise EndOfSource(self.cfg.path)
            self._skipped_before += self._rec.incomplete_frames
            self._rec.close()
            self._pacer.loop(self._period_ns)
            self._scans = self._open()
            scan = next(self._scans, None)
            if scan is None:
                raise EndOfSource(self.cfg.path)
        self._pacer.wait(scan.stamp_ns)
        scan = dataclasses.replace(scan, sensor=self.sensor)
        return restamp(scan, self.clock.now_ns()) if self.cfg.restamp else scan

    def close(self) -> None:
        self._rec.close()


class _Kitti:
    def __init__(self, cfg: KittiSource, sensor: str, clock: Clock) -> None:
        from forksense.lidar import kitti

        self._kitti = kitti
        self.cfg, self.sensor, self.clock = cfg, sensor, clock
        self.dataset = kitti.KittiDataset(cfg.root, label_map=cfg.label_map, require_labels=False)
        self._indices = [
            i for i, f in enumerate(self.dataset.frames) if cfg.sequence is None or f.sequence == cfg.sequence
        ]
        if not self._indices:
            raise kitti.KittiFormatError(f"{cfg.root}: no frames (sequence {cfg.sequence})")
        meta = self.dataset.sequence_meta(self.dataset.frames[self._indices[0]].sequence) or {}
        self.metadata_json = json.dumps(meta["ouster_metadata"]) if meta.get("ouster_metadata") else ""
        self._pacer = Pacer(clock, cfg.rate)
        self._next = 0
        self.skipped = 0  # frames that could not be read (see next_scan)

    def next_scan(self) -> RawScan | None:
        if self._next == len(self._indices):
            if not self.cfg.loop:
                raise EndOfSource(self.cfg.root)
            self._next = 0
            self._pacer.loop(100_000_000)  # the KITTI layout has no frame rate: 10 Hz
        index = self._indices[self._next]
        self._next += 1  # before the read: a bad frame is skipped, not read again forever
        try:
            frame = self.dataset.read(index)
        except (self._kitti.KittiFormatError, OSError, ValueError):
            # changed, truncated or deleted since the dataset was opened: counted (source_skipped) and
            # dropped, so the service goes on instead of a restart that meets the same frame again
            self.skipped += 1
            return None
        self._pacer.wait(frame.stamp_ns)
        scan = dataclasses.replace(self._kitti.to_raw_scan(frame), sensor=self.sensor)
        return restamp(scan, self.clock.now_ns())  # dataset stamps are relative: always restamp

    def close(self) -> None:
        pass


class _Sim:
    """Renders the simulator at the wall-clock time since start, at the truck pose `pose()` gives."""

    def __init__(self, cfg: SimSource, sensor: str, clock: Clock, pose: Callable[[], Pose | None]) -> None:
        from services.ingest.sim.simulator import SimConfig, YardSimulator, default_mounts

        scenario = None
        if cfg.scenario_path:
            from forksense.scenario import load_scenario

            scenario = load_scenario(cfg.scenario_path)
        sim_cfg = SimConfig(
            columns=cfg.columns,
            rows=cfg.rows,
            metadata_path=cfg.metadata_path,
            backend=cfg.backend,
            sensors=default_mounts(cfg.mounts_file),
            ego_returns=cfg.ego_returns,
        )
        self.sim = YardSimulator(sim_cfg, cfg.seed, scenario=scenario)
        if sensor not in self.sim.sensor_ids:
            raise ValueError(f"simulator has no sensor {sensor!r} (has {self.sim.sensor_ids})")
        self.cfg, self.sensor, self.clock, self.pose = cfg, sensor, clock, pose
        self.metadata_json = self.sim.metadata[sensor]  # one metadata per simulated sensor
        self._t0_ns: int | None = None
        self._frames = 0
        self.skipped = 0  # rendering slower than the period: frames skipped, counted

    def next_scan(self) -> RawScan | None:
        period_ns = int(self.cfg.period_ms * 1e6)
        now = self.clock.now_ns()
        if self._t0_ns is None:
            self._t0_ns = -(-now // period_ns) * period_ns if self.cfg.phase_lock else now
        due = self._t0_ns + self._frames * period_ns
        if due > now:
            self.clock.sleep_s((due - now) / 1e9)
        elif now - due >= period_ns:  # behind by whole periods: skip them, do not burst
            skipped = (now - due) // period_ns
            self.skipped += int(skipped)
            self._frames += int(skipped)
        capture_ns = self._t0_ns + self._frames * period_ns
        self._frames += 1
        epoch = self._t0_ns if self.cfg.epoch_ns is None else self.cfg.epoch_ns
        scan = self.sim.render(self.sensor, self.pose(), max(capture_ns - epoch, 0) / 1e9)
        return restamp(scan, capture_ns)

    def close(self) -> None:
        pass


def open_scan_source(
    cfg: OusterLiveSource | RecordingSource | KittiSource | SimSource,
    sensor: str,
    clock: Clock | None = None,
    pose: Callable[[], Pose | None] = lambda: None,
) -> ScanSource:
    """The source the config names. Raises RecordingError / KittiFormatError / OSError on bad inputs."""
    clock = clock or Clock()
    if isinstance(cfg, OusterLiveSource):
        return _Live(cfg, sensor)
    if isinstance(cfg, RecordingSource):
        return _Recording(cfg, sensor, clock)
    if isinstance(cfg, KittiSource):
        return _Kitti(cfg, sensor, clock)
    return _Sim(cfg, sensor, clock, pose)
