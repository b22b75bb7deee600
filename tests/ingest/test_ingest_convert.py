"""RawScan <-> LidarScan / GroundTruth: exact round trips through serialised bytes, checked errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from forksense.contracts import codec
from forksense.contracts.messages import Header, LidarScan
from forksense.lidar.scan import RawScan
from services.ingest import convert


def _through_bytes(msg):
    """What a subscriber gets: the message's payload decoded again (a split payload for these)."""
    payload = codec.encode(msg)
    assert payload.startswith(codec.TAIL_MAGIC)
    return codec.decode(type(codec.message_of(msg)), payload)


def test_ouster_scan_round_trip(synthetic_ouster):
    meta = synthetic_ouster.metadata(columns=512)
    scan = synthetic_ouster.scan(meta, 3)
    sha = convert.metadata_sha256(meta)
    msg = _through_bytes(convert.scan_to_message(scan, sha))
    assert msg.header.stamp_ns == scan.stamp_ns and msg.header.valid and msg.metadata_sha256 == sha
    assert msg.header.frame_id == "os_sensor/front" and not msg.destaggered
    back = convert.message_to_scan(msg)
    for name in ("range_mm", "reflectivity", "signal", "column_timestamp_ns", "column_status"):
        np.testing.assert_array_equal(getattr(back, name), getattr(scan, name), err_msg=name)
    assert back.xyz_m is None and back.frame_counter == 3


def test_point_scan_round_trip():
    rng = np.random.default_rng(1)
    scan = RawScan(
        sensor="velodyne",
        frame_counter=9,
        stamp_ns=123,
        reflectivity=rng.integers(0, 255, (4, 6), np.uint8),
        column_timestamp_ns=np.full(6, 123, np.uint64),
        xyz_m=rng.normal(size=(4, 6, 3)).astype(np.float32),
        destaggered=True,
    )
    back = convert.message_to_scan(_through_bytes(convert.scan_to_message(scan, "")))
    np.testing.assert_array_equal(back.xyz_m, scan.xyz_m)
    assert back.range_mm is None and back.signal is None and back.destaggered


def test_truth_round_trip(synthetic_ouster):
    scan = synthetic_ouster.scan(synthetic_ouster.metadata(columns=512), 0)
    gt = _through_bytes(convert.truth_message(scan))
    labels, inst = convert.truth_arrays(gt, scan.shape)
    np.testing.assert_array_equal(labels, scan.labels)
    np.testing.assert_array_equal(inst, scan.instances)
    assert gt.header.stamp_ns == scan.stamp_ns
    assert gt.destaggered is False and scan.destaggered is False  # staggered, like its LidarScan
    assert _through_bytes(convert.truth_message(dataclasses.replace(scan, destaggered=True))).destaggered
    with pytest.raises(codec.PayloadError):
        convert.truth_arrays(gt, (scan.shape[0], scan.shape[1] + 1))


def test_bad_messages_raise_payload_error(synthetic_ouster):
    scan = synthetic_ouster.scan(synthetic_ouster.metadata(columns=512), 0)
    tail = convert.scan_to_message(scan, "").tail
    arrays = {name: codec.from_tensor(view) for name, view in tail.items()}

    def message(**change):
        fields = {k: v for k, v in {**arrays, **change}.items() if v is not None}
        return _through_bytes(codec.split(LidarScan(header=Header(valid=True), sensor="front"), fields))

    convert.message_to_scan(message())  # the unchanged arrays are fine
    for bad in (
        message(range_mm=np.zeros((3, 3), np.uint32)),  # wrong shape
        message(range_mm=None),  # no points at all
        message(reflectivity=np.zeros(scan.shape, np.float32)),  # wrong dtype
    ):
        with pytest.raises(codec.PayloadError):
            convert.message_to_scan(bad)
