"""Ouster readers and writers: genuine recordings against ouster-sdk's own decoding, synthetic round
trips through OSF and pcap, one-line errors for broken inputs, a live sensor on loopback UDP."""

from __future__ import annotations

import os
import socket
import threading

import numpy as np
import pytest
from helpers import free_ports
from ouster.sdk import core, open_source

from forksense.lidar import ouster_io
from forksense.lidar.scan import RawScan

OSF = "pose_delta_1_128.osf"
PCAP = "OS-0-128-U1_v2.3.0_1024x10.pcap"


def assert_same_scan(a: RawScan, b: RawScan, labels=True) -> None:
    assert a.frame_counter == b.frame_counter and a.stamp_ns == b.stamp_ns
    for name in ("range_mm", "reflectivity", "signal", "column_timestamp_ns", "column_status"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    if labels:
        np.testing.assert_array_equal(a.labels, b.labels)
        np.testing.assert_array_equal(a.instances, b.instances)


# ---- genuine recordings -------------------------------------------------------------------------------


def _sdk_frames(path):
    """Frames decoded by ouster-sdk alone, keyed by frame id."""
    return {f.frame_id: f for fs in open_source(str(path), collate=False) for f in fs if f is not None}


def _check_against_sdk(path, expected_frames, shape):
    sdk = _sdk_frames(path)
    with ouster_io.open_recording(path) as rec:
        scans = list(rec)
        assert len(scans) == expected_frames == len(sdk)
        for index, scan in scans:
            frame, info = sdk[scan.frame_counter], rec.sensor_info[index]
            assert scan.shape == shape and not scan.destaggered and scan.complete
            np.testing.assert_array_equal(scan.range_mm, frame.field(core.ChanField.RANGE))
            np.testing.assert_array_equal(scan.reflectivity, frame.field(core.ChanField.REFLECTIVITY))
            np.testing.assert_array_equal(scan.column_timestamp_ns, frame.timestamp)
            # Points: our range image through our XYZLut helper vs the SDK's XYZLut applied to its frame.
            ours = ouster_io.xyz_from_range(info, scan.range_mm)
            theirs = core.XYZLut(info)(frame)
            np.testing.assert_array_equal(ours, theirs)
            assert np.all(ours[scan.range_mm == 0] == 0)
            assert np.count_nonzero(scan.range_mm) == np.count_nonzero(np.linalg.norm(theirs, axis=2))
    return scans, rec


def test_genuine_osf_dual_return_2048(shared_data):
    scans, rec = _check_against_sdk(shared_data / OSF, 2, (128, 2048))
    assert sorted(i for i, _ in scans) == [0, 1] and len(rec.metadata_json) == 2
    for _, scan in scans:
        valid = np.count_nonzero(scan.range_mm) / scan.range_mm.size
        assert 0.42 <= valid <= 0.54  # as documented for this recording
    summary = ouster_io.metadata_summary(rec.metadata_json[0])
    assert summary["product"] == "OS-0-128" and summary["columns"] == 2048 and summary["fps"] == 10


def test_genuine_pcap_low_data_1024(shared_data):
    scans, rec = _check_against_sdk(shared_data / PCAP, 1, (128, 1024))
    assert scans[0][1].signal is None  # RNG15_RFL8_NIR8 has no signal field
    summary = ouster_io.metadata_summary(rec.metadata_json[0])
    assert (summary["product"], summary["rows"], summary["profile"]) == ("OS-0-128", 128, "RNG15_RFL8_NIR8")


# ---- synthetic round trips ----------------------------------------------------------------------------


def test_osf_round_trip_with_labels(tmp_path, synthetic_ouster):
    so = synthetic_ouster
    meta = so.metadata()
    scans = [so.scan(meta, k) for k in range(3)]
    path = tmp_path / "s.osf"
    with ouster_io.OsfWriter(path, [meta]) as writer:
        for scan in scans:
            writer.write(0, scan)
    with ouster_io.open_recording(path, sensor_names=["front"]) as rec:
        back = list(rec)
    assert [i for i, _ in back] == [0, 0, 0] and back[0][1].sensor == "front"
    for scan, (_, got) in zip(scans, back, strict=True):
        assert_same_scan(scan, got)


def test_osf_two_sensors_keep_their_index(tmp_path, synthetic_ouster):
    so = synthetic_ouster
    metas = [so.metadata(sn=1001), so.metadata(columns=512, sn=1002)]
    path = tmp_path / "two.osf"
    with ouster_io.OsfWriter(path, metas) as writer:
        for k in range(2):
            for idx, meta in enumerate(metas):
                writer.write(idx, so.scan(meta, k, seed=idx))
    with ouster_io.open_recording(path) as rec:
        back = list(rec)
        assert rec.sensor_names == ["1001", "1002"]
    assert sorted((i, s.shape[1]) for i, s in back) == [(0, 1024), (0, 1024), (1, 512), (1, 512)]


def test_pcap_round_trip(tmp_path, synthetic_ouster):
    so = synthetic_ouster
    meta = so.metadata()
    scans = [so.scan(meta, k, labels=False) for k in range(3)]
    path = tmp_path / "s.pcap"
    assert ouster_io.write_pcap(path, meta, scans) == 3 * 1024 // 16
    with ouster_io.open_recording(path) as rec:
        back = list(rec)
    for scan, (_, got) in zip(scans, back, strict=True):
        assert_same_scan(scan, got, labels=False)
        assert got.labels is None


def test_destaggered_scan_is_staggered_on_write(tmp_path, synthetic_ouster):
    so = synthetic_ouster
    meta = so.metadata()
    info = core.SensorInfo(meta)
    scan = so.scan(meta, 0)
    flat = RawScan(
        sensor="front",
        frame_counter=0,
        stamp_ns=scan.stamp_ns,
        reflectivity=ouster_io.destagger(info, scan.reflectivity),
        column_timestamp_ns=scan.column_timestamp_ns,
        range_mm=ouster_io.destagger(info, scan.range_mm),
        destaggered=True,
    )
    with ouster_io.OsfWriter(tmp_path / "d.osf", [meta]) as writer:
        writer.write(0, flat)
    (_, got), *_ = list(ouster_io.open_recording(tmp_path / "d.osf"))
    np.testing.assert_array_equal(got.range_mm, scan.range_mm)


# ---- broken inputs ------------------------------------------------------------------------------------


def _write_synthetic_pcap(so, tmp_path, name="s.pcap"):
    meta = so.metadata()
    path = tmp_path / name
    ouster_io.write_pcap(path, meta, [so.scan(meta, 0, labels=False)])
    return path


def _broken(so, tmp_path, kind):
    if kind == "truncated_pcap":
        path = _write_synthetic_pcap(so, tmp_path)
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif kind == "garbage_pcap":
        path = _write_synthetic_pcap(so, tmp_path)
        path.write_bytes(os.urandom(4096))
    elif kind == "missing_json":
        path = _write_synthetic_pcap(so, tmp_path)
        path.with_suffix(".json").unlink()
    elif kind == "bad_json":
        path = _write_synthetic_pcap(so, tmp_path)
        path.with_suffix(".json").write_text("{not json")
    elif kind == "mismatched_json":  # metadata of another mode: no packet fits
        path = _write_synthetic_pcap(so, tmp_path)
        path.with_suffix(".json").write_text(so.metadata(columns=2048))
    elif kind in ("truncated_osf", "garbage_osf"):
        path = tmp_path / "s.osf"
        meta = so.metadata()
        with ouster_io.OsfWriter(path, [meta]) as writer:
            writer.write(0, so.scan(meta, 0))
        data = path.read_bytes()
        path.write_bytes(data[:5000] if kind == "truncated_osf" else os.urandom(len(data)))
    elif kind == "missing_file":
        path = tmp_path / "none.osf"
    else:
        path = tmp_path / "scan.txt"
        path.write_text("hello")
    return path


@pytest.mark.parametrize(
    "kind",
    ["truncated_pcap", "garbage_pcap", "missing_json", "bad_json", "mismatched_json", "truncated_osf",
     "garbage_osf", "missing_file", "wrong_extension"],
)  # fmt: skip
def test_broken_inputs_give_one_line_errors(tmp_path, kind, synthetic_ouster):
    path = _broken(synthetic_ouster, tmp_path, kind)
    with pytest.raises(ouster_io.RecordingError) as err:
        with ouster_io.open_recording(path) as rec:
            list(rec)
    text = str(err.value)
    assert "\n" not in text and (str(path) in text or str(path.with_suffix(".json")) in text), text


def test_writer_rejects_point_sources(tmp_path, synthetic_ouster):
    so = synthetic_ouster
    meta = so.metadata()
    scan = so.scan(meta, 0)
    scan.range_mm = None
    with (
        ouster_io.OsfWriter(tmp_path / "x.osf", [meta]) as writer,
        pytest.raises(ValueError, match="range_mm"),
    ):
        writer.write(0, scan)


# ---- live sensor on loopback --------------------------------------------------------------------------


def _read_until(live, count, tries=40):
    got = []
    for _ in range(tries):
        scan = live.read()
        if scan is not None:
            got.append(scan.frame_counter)
            if len(got) == count:
                break
    return got


@pytest.mark.integration
def test_live_sensor_times_out_and_recovers(synthetic_ouster):
    so = synthetic_ouster
    port, imu_port = free_ports(2, socket.SOCK_DGRAM)
    meta = so.metadata(port=port)
    live = ouster_io.open_live("127.0.0.1", port, imu_port, meta, timeout_s=0.2, sensor="front")
    try:
        assert live.read() is None and live.timeouts == 1  # nothing sent yet: returns, never hangs
        sender = threading.Thread(target=so.send, args=(meta, [1, 2, 3], port, 0.02))
        sender.start()
        assert _read_until(live, 3) == [1, 2, 3]
        sender.join()
        assert live.read() is None  # the sensor went quiet
        sender = threading.Thread(target=so.send, args=(meta, [7, 8], port, 0.02))
        sender.start()
        assert _read_until(live, 2) == [7, 8]  # and came back
        sender.join()
    finally:
        live.close()


def test_osf_fields_fixed_per_stream_and_sensor_names_kept(tmp_path, synthetic_ouster):
    so = synthetic_ouster
    meta = so.metadata(columns=512)
    unlabeled = so.scan(meta, 1, labels=False)
    labelled = so.scan(meta, 2)
    path = tmp_path / "mixed.osf"
    with ouster_io.OsfWriter(path, [meta], labels=True, sensor_names=["rear_down"]) as writer:
        writer.write(0, unlabeled)  # zeros = unlabeled, so every frame of the stream has label fields
        writer.write(0, labelled)
    with ouster_io.open_recording(path) as rec:
        (_, a), (_, b) = list(rec)
        assert rec.sensor_names == ["rear_down"] and a.sensor == "rear_down"
    assert not a.labels.any() and not a.instances.any()
    np.testing.assert_array_equal(b.labels, labelled.labels)
    with ouster_io.OsfWriter(tmp_path / "first.osf", [meta]) as writer:
        writer.write(0, unlabeled)  # labels=None: the first scan decides (none)
        writer.write(0, labelled)
    assert all(s.labels is None for _, s in ouster_io.open_recording(tmp_path / "first.osf"))
