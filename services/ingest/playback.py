"""`forksense record` and `forksense replay`: Zenoh glue between the scan streams and OSF files.

record: subscribes to `fk/{vehicle}/lidar/{sensor}/scan` and `fk/{vehicle}/sim/truth/{sensor}` of the
named sensors, fetches each sensor's metadata from `.../info`, writes one OSF (labels when ground truth
came with the scans; sensor ids in the metadata's user_data). replay: publishes a recording's scans again
on their scan streams (and labels on the truth streams), paced by their stamps, serving `.../info`.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

from forksense.contracts import topics
from forksense.lidar import ouster_io
from node.runtime import Service, now_ns, stamp
from services.ingest import convert
from services.ingest.matching import StampShift, TruthMatcher
from services.ingest.sources import Clock, Pacer

log = logging.getLogger("forksense.ingest")


def fetch_metadata(svc: Service, sensors: list[str], timeout_s: float) -> list[str]:
    metas = []
    for sensor in sensors:
        key = topics.SENSOR_INFO_KEY.format(vehicle=svc.vehicle, sensor=sensor)
        deadline, payload = time.monotonic() + timeout_s, None
        while payload is None and svc.running and time.monotonic() < deadline:
            payload = svc.query(key, timeout_s=1.0)
        if payload is None:
            raise ouster_io.RecordingError(f"{key}: no metadata served (is ingest for {sensor!r} running?)")
        metas.append(payload.decode())
    return metas


def record(
    svc: Service,
    out: Path,
    sensors: list[str],
    duration_s: float | None,
    frames: int | None,
    labels: bool | None,
    wait_s: float = 20.0,
) -> dict:
    """Record until stopped, `duration_s` passed or `frames` written; returns counts."""
    metas = fetch_metadata(svc, sensors, wait_s)
    index = {s: k for k, s in enumerate(sensors)}
    scans = {s: svc.subscriber("scan", depth=8, sensor=s) for s in sensors}
    truths = {s: svc.subscriber("sim_truth", depth=8, sensor=s) for s in sensors}
    matcher, written = TruthMatcher(), dict.fromkeys(sensors, 0)
    end = time.monotonic() + duration_s if duration_s else None
    with ouster_io.OsfWriter(out, metas, labels=labels, sensor_names=sensors) as writer:

        def write(ready):
            for scan in ready:
                if scan.range_mm is None:
                    svc.count("unrecordable")  # point sources (KITTI folders) have no Ouster frame
                    continue
                writer.write(index[scan.sensor], scan)
                written[scan.sensor] += 1

        while svc.running and (end is None or time.monotonic() < end):
            if frames is not None and sum(written.values()) >= frames:
                break
            idle = True
            for s in sensors:
                while (msg := scans[s].poll()) is not None:
                    idle = False
                    write(matcher.scan(_scan_of(svc, msg, s)))
                while (gt := truths[s].poll()) is not None:
                    idle = False
                    shape = tuple(int(d) for d in gt.labels.shape)
                    write(matcher.truth(s, gt.header.stamp_ns, convert.truth_arrays(gt, shape)))
            if idle:
                svc.wait(0.005)
        write(matcher.flush())
    drops = {s: scans[s].meter.dropped for s in sensors}
    return {
        "out": str(out),
        "frames": written,
        "labelled": matcher.labelled,
        "drops": drops,
        "unrecordable": svc.counters["unrecordable"],
    }


def _scan_of(svc: Service, msg, sensor: str):
    return dataclasses.replace(convert.message_to_scan(msg), sensor=sensor)


def replay(
    svc: Service,
    path: Path,
    rate: float,
    loop: bool,
    restamp: bool,
    meta: str | None = None,
    sensors: list[str] | None = None,
) -> dict:
    """Publish a recording's scans on their streams; returns how many were published per sensor.

    sensors: the sensor names to publish under, one per sensor of the recording in its order (default:
    the names forksense recorded, else the serial numbers)."""
    rec = ouster_io.open_recording(path, meta=meta, sensor_names=sensors)
    names = rec.sensor_names
    period_ns = min(ouster_io.frame_period_ns(m) for m in rec.metadata_json)
    shas = [convert.metadata_sha256(m) for m in rec.metadata_json]
    for name, metadata in zip(names, rec.metadata_json, strict=True):
        key = topics.SENSOR_INFO_KEY.format(vehicle=svc.vehicle, sensor=name)
        svc.queryable(key, lambda m=metadata: m.encode())
    pubs = {n: svc.publisher("scan", sensor=n) for n in names}
    truth = {n: svc.publisher("sim_truth", sensor=n) for n in names}
    pacer, shift, published = Pacer(Clock(sleep_s=svc.wait), rate), StampShift(), dict.fromkeys(names, 0)
    while svc.running:
        for index, scan in rec:
            if not svc.running:
                break
            pacer.wait(scan.stamp_ns)
            scan = shift(scan, now_ns()) if restamp else scan
            with svc.stage("replay") as st:
                msg = convert.scan_to_message(scan, shas[index])
            stamp(msg.header, "replay", st.start_ns, st.end_ns)
            pubs[names[index]].put(msg)
            if scan.labels is not None:
                truth[names[index]].put(convert.truth_message(scan))
            published[names[index]] += 1
        rec.close()
        if not loop or not svc.running:
            break
        rec = ouster_io.open_recording(path, meta=meta, sensor_names=sensors)
        pacer.loop(period_ns)
        shift.restart()
    return {"path": str(path), "published": published}
