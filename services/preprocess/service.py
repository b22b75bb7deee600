"""The preprocess service, one process per sensor (docs/design.md, the graph and streams).

In:  `fk/{vehicle}/lidar/{sensor}/scan`  LidarScan, 10 Hz, ring channel (latest wins)
     `fk/{vehicle}/lidar/{sensor}/info`  sensor metadata JSON (queried when the scan's hash changes)
Out: `fk/{vehicle}/lidar/{sensor}/frame` Frame, 10 Hz: model input packed per the config's InputSpec,
     valid mask and vehicle-frame points; its header keeps the scan's stamps plus a "preprocess" stamp.

Zenoh glue only; the work is services/preprocess/frames.py over forksense/lidar/preprocessing.py.
Run: `python -m services.preprocess.service --config deploy/config/preprocess_front.yaml`.
"""

from __future__ import annotations

import logging
import sys

from forksense.contracts import topics
from node.runtime import Service, run_service, stamp
from services.preprocess.config import PreprocessConfig, check_card
from services.preprocess.counters import COUNTERS
from services.preprocess.frames import FrameBuilder

log = logging.getLogger("forksense")


def metadata_fetcher(svc: Service, cfg: PreprocessConfig):
    key = topics.SENSOR_INFO_KEY.format(vehicle=cfg.vehicle, sensor=cfg.sensor)

    def fetch() -> str | None:
        svc.count("metadata_queries")
        try:
            payload = svc.query(key, timeout_s=cfg.metadata_timeout_s)
        except Exception as exc:  # zenoh.ZError and friends: the scan is dropped and counted
            svc.ratelog.warning("metadata", f"metadata query on {key} failed: {exc}")
            return None
        if payload is None:
            svc.ratelog.warning("metadata", f"no sensor metadata on {key}")
            return None
        return payload.decode("utf-8", errors="replace")

    return fetch


def body(svc: Service, cfg: PreprocessConfig) -> None:
    check_card(cfg)
    builder = FrameBuilder(cfg)
    fetch = metadata_fetcher(svc, cfg)
    scans = svc.subscriber("scan", sensor=cfg.sensor)
    frames = svc.publisher("frame", sensor=cfg.sensor)
    svc.status = f"{cfg.sensor}: {','.join(cfg.input.channels)} {cfg.input.height}x{cfg.input.width}"
    while svc.running:
        scan = scans.recv(timeout_s=0.5)
        if scan is None:
            continue
        with svc.stage("preprocess") as st:
            frame, reason = builder.build(scan, fetch)
        if frame is None:
            svc.count(reason)
            svc.ratelog.warning(reason, f"{cfg.sensor}: scan dropped ({reason}): {builder.last_error}")
            continue
        if not frame.header.valid:
            svc.count("frames_invalid")
        stamp(frame.header, "preprocess", st.start_ns, st.end_ns)
        frames.put(frame)


CONFIG_MODEL = PreprocessConfig  # the launcher validates a graph's configs against it before starting


def main(argv: list[str] | None = None) -> int:
    return run_service("preprocess", CONFIG_MODEL, body, argv, instance_field="sensor", counters=COUNTERS)


if __name__ == "__main__":
    sys.exit(main())
