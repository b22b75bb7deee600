"""Genuine OS0-128 frames (../shared/data/ouster) through the recorder: staggered scans come out
destaggered exactly as ouster-sdk's own destagger does it."""

from __future__ import annotations

import numpy as np
import rerun as rr

from forksense.contracts import messages as m
from forksense.contracts.codec import to_tensor
from forksense.lidar import ouster_io
from forksense.lidar.ouster_io import pixel_shifts as shifts_from_metadata
from services.recorder import snapshot
from services.recorder.config import RecorderConfig
from services.recorder.dispatch import MessageLogger


def scan_message(scan, seq: int) -> m.LidarScan:
    msg = m.LidarScan(sensor="front", frame_counter=scan.frame_counter, destaggered=False)
    msg.header.stamp_ns, msg.header.seq, msg.header.source, msg.header.valid = (
        scan.stamp_ns,
        seq,
        "ingest",
        True,
    )
    to_tensor(scan.range_mm.astype(np.uint32), msg.range_mm)
    to_tensor(scan.reflectivity.astype(np.uint8), msg.reflectivity)
    return msg


def test_real_osf_scans_are_destaggered_like_ouster_sdk(shared_data, tmp_path):
    every = {"every_nth": {"scan": 1}}
    with ouster_io.open_recording(shared_data / "pose_delta_1_128.osf") as recording:
        info = recording.sensor_info[0]
        scans = [s for _, s in recording]
        metadata = recording.metadata_json[0]
    assert len(scans) == 2
    rec = rr.RecordingStream("forksense_test", recording_id="osf")
    rec.save(str(tmp_path / "osf.rrd"))
    logger = MessageLogger(rec, RecorderConfig(decimation=every))
    logger.shift_source = lambda sensor: shifts_from_metadata(metadata)
    for i, scan in enumerate(scans):
        assert logger.handle("fk/fk1/lidar/front/scan", scan_message(scan, i + 1).SerializeToString())
    rec.flush()
    rec.disconnect()
    ent = snapshot.read(tmp_path / "osf.rrd")
    assert [r.capture_ns for r in ent["/images/front/range"]] == [s.stamp_ns for s in scans]
    for row, scan in zip(ent["/images/front/range"], scans, strict=True):
        expected = ouster_io.destagger(info, scan.range_mm.astype(np.uint32))
        np.testing.assert_array_equal(snapshot.image(row, "DepthImage"), expected)  # exact mm
    refl = snapshot.image(ent["/images/front/reflectivity"][-1], "Image")
    np.testing.assert_array_equal(refl, ouster_io.destagger(info, scans[-1].reflectivity.astype(np.uint8)))


def test_both_metadata_generations_give_the_pixel_shifts(shared_data):
    for name in ("OS-0-128-U1_v2.3.0_1024x10.json", "imu_zm_no_lidar_0.json"):
        text = (shared_data / name).read_text()
        info = ouster_io.parse_sensor_info(text, name)
        np.testing.assert_array_equal(shifts_from_metadata(text), np.asarray(info.format.pixel_shift_by_row))
    assert shifts_from_metadata("not json") is None and shifts_from_metadata("{}") is None
