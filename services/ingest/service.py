"""The ingest service: one process per sensor, scans from its source onto the scan stream.

Streams out: `fk/{vehicle}/lidar/{sensor}/scan` (LidarScan, 10 Hz, staggered as the sensor delivers it),
`fk/{vehicle}/sim/truth/{sensor}` (GroundTruth, 10 Hz, for labelled sources), Health (1 Hz). Queryable:
`fk/{vehicle}/lidar/{sensor}/info` answers the sensor's metadata JSON (its sha256 is in every LidarScan).
Stream in (simulator only): `fk/{vehicle}/sim/vehicle/pose` (`sim_pose`, 50 Hz) for the truck pose (x_m, y_m,
yaw_rad) that the vehicle simulator drives.

A live sensor that goes quiet is reported (Health status, counter `silent_periods`), nothing stale is
published, the loop never blocks beyond the source timeout, and scans flow again when packets do.
Frames the source dropped (incomplete, or simulated too late for the period) are counted in
`source_skipped`.
Run: `python -m services.ingest.service --config deploy/config/ingest_front.yaml` or `forksense ingest`.
"""

from __future__ import annotations

import logging
import sys

from forksense.config import ConfigError
from forksense.contracts import topics
from forksense.lidar.kitti import KittiFormatError
from node.runtime import Service, now_ns, run_service, stamp
from services.ingest import convert
from services.ingest.config import IngestSettings
from services.ingest.counters import COUNTERS
from services.ingest.sources import Clock, EndOfSource, Pose, ScanSource, SimSource, open_scan_source

log = logging.getLogger("forksense.ingest")


class PoseFromState:
    """The latest truck pose from the simulator's pose stream (None until one arrives: the route's)."""

    def __init__(self, svc: Service) -> None:
        self._states = svc.subscriber("sim_pose", depth=1)
        self._pose: Pose | None = None

    def __call__(self) -> Pose | None:
        while (state := self._states.poll()) is not None:
            self._pose = (state.x_m, state.y_m, state.yaw_rad)
        return self._pose


def _open(svc: Service, cfg: IngestSettings) -> ScanSource:
    pose = PoseFromState(svc) if isinstance(cfg.source, SimSource) else (lambda: None)
    try:
        return open_scan_source(cfg.source, cfg.sensor, Clock(sleep_s=svc.wait), pose=pose)
    except (KittiFormatError, OSError, ValueError, RuntimeError) as exc:  # RecordingError is a RuntimeError
        raise ConfigError(f"ingest {cfg.sensor}: {exc}") from None


class SilenceWatch:
    """Turns gaps in a live source into Health status and a counter, once per silent period."""

    def __init__(self, svc: Service, sensor: str, silent_after_ms: int) -> None:
        self.svc, self.sensor, self.limit_ns = svc, sensor, silent_after_ms * 1_000_000
        self.last_ns = now_ns()
        self.silent = False

    def scan(self) -> None:
        if self.silent:
            log.info("sensor %s is back", self.sensor)
        self.last_ns, self.silent = now_ns(), False
        self.svc.status = "running"

    def nothing(self) -> None:
        gap_ms = (now_ns() - self.last_ns) / 1e6
        if gap_ms * 1e6 >= self.limit_ns and not self.silent:
            self.silent = True
            self.svc.count("silent_periods")
            log.warning("sensor %s silent for %.0f ms", self.sensor, gap_ms)
        if self.silent:
            self.svc.status = f"no data from sensor {self.sensor} for {gap_ms:.0f} ms"


def body(svc: Service, cfg: IngestSettings) -> None:
    source = _open(svc, cfg)
    svc.on_close(source.close)
    metadata = source.metadata_json
    sha = convert.metadata_sha256(metadata) if metadata else ""
    info_key = topics.SENSOR_INFO_KEY.format(vehicle=svc.vehicle, sensor=cfg.sensor)
    svc.queryable(info_key, lambda: metadata.encode() if metadata else None)
    scans = svc.publisher("scan", sensor=cfg.sensor)
    truth = svc.publisher("sim_truth", sensor=cfg.sensor) if cfg.publish_truth else None
    watch = SilenceWatch(svc, cfg.sensor, cfg.silent_after_ms)
    log.info("ingest %s from %s, metadata sha256 %s", cfg.sensor, cfg.source.kind, sha[:12] or "none")
    while svc.running:
        try:
            scan = source.next_scan()
        except EndOfSource:
            svc.status = "end of source"
            log.info("source finished after %d scans", scans.meter.received)
            return
        svc.counters["source_skipped"] = source.skipped
        if scan is None or not svc.running:
            watch.nothing()
            continue
        watch.scan()
        with svc.stage("ingest") as st:
            msg = convert.scan_to_message(scan, sha)
        stamp(msg.header, "ingest", st.start_ns, st.end_ns)
        scans.put(msg)
        if truth is not None and scan.labels is not None:
            truth.put(convert.truth_message(scan))


CONFIG_MODEL = IngestSettings  # the launcher validates a graph's configs against it before starting


def main(argv: list[str] | None = None) -> int:
    return run_service("ingest", CONFIG_MODEL, body, argv, instance_field="sensor", counters=COUNTERS)


if __name__ == "__main__":
    sys.exit(main())
