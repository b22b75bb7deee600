"""The ingest service as a real process on loopback: a live sensor over UDP that goes quiet and comes
back, the simulator driven by the vehicle state, the metadata queryable, config errors."""

from __future__ import annotations

import hashlib
import socket
import time

import numpy as np
import pytest
from helpers import collect, drain, free_ports, open_test_session, start_with_config, stop, zenoh_section

from forksense.contracts import topics
from forksense.contracts.messages import GroundTruth, Header, Health, LidarScan, VehicleState
from services.ingest import convert


def start(tmp_path, port, source, **extra):
    cfg = {
        "zenoh": zenoh_section(listen=[port]),
        "health_period_ms": 200,
        "sensor": "front",
        "source": source,
    }
    return start_with_config(["services.ingest.service"], {**cfg, **extra}, tmp_path / "ingest.yaml")


def query_info(session, key, deadline_s=20.0) -> bytes:
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        for reply in session.get(key, timeout=1.0):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
        time.sleep(0.2)
    raise AssertionError(f"no reply on {key}")


@pytest.mark.integration
def test_live_sensor_silence_is_reported_and_recovers(tmp_path, synthetic_ouster, free_port):
    import zenoh

    so = synthetic_ouster
    port, (udp, imu_udp) = free_port, free_ports(2, socket.SOCK_DGRAM)
    meta = so.metadata(columns=512, port=udp)
    (tmp_path / "meta.json").write_text(meta)
    source = {
        "kind": "ouster",
        "lidar_port": udp,
        "imu_port": imu_udp,
        "metadata_path": str(tmp_path / "meta.json"),
        "timeout_ms": 150,
    }
    proc = start(tmp_path, port, source, silent_after_ms=300)
    session = open_test_session(connect=[port])
    try:
        scans = session.declare_subscriber("fk/fk1/lidar/front/scan", zenoh.handlers.FifoChannel(64))
        health = session.declare_subscriber("fk/fk1/health/ingest_front", zenoh.handlers.FifoChannel(64))
        served = query_info(session, "fk/fk1/lidar/front/info")
        sha = hashlib.sha256(served).hexdigest()
        so.send(meta, [1, 2, 3], udp, gap_s=0.1)
        got = collect(scans, LidarScan, 3)
        assert [m.frame_counter for m in got] == [1, 2, 3]
        assert all(m.metadata_sha256 == sha and m.header.valid for m in got)
        back = convert.message_to_scan(got[1])
        np.testing.assert_array_equal(back.range_mm, so.scan(meta, 2, labels=False).range_mm)
        assert got[0].header.stages[-1].stage == "ingest"
        # The sensor goes quiet: nothing is published, Health says so.
        assert drain(scans, LidarScan, 1.0) == []
        statuses = [h for h in drain(health, Health, 0.5) if "no data from sensor front" in h.status]
        assert statuses and statuses[-1].counters["silent_periods"] >= 1  # at start, and now
        silent_periods = statuses[-1].counters["silent_periods"]
        so.send(meta, [7, 8], udp, gap_s=0.1)
        assert [m.frame_counter for m in collect(scans, LidarScan, 2)] == [7, 8]
        later = drain(health, Health, 0.3)
        assert any(h.status == "running" for h in later)  # recovered (reported before the next gap)
        assert max(h.counters["silent_periods"] for h in later) <= silent_periods + 1
    finally:
        session.close()
        code, _, err = stop(proc)
    assert code == 0, err[-2000:]


@pytest.mark.integration
def test_sim_source_follows_sim_pose_and_publishes_truth(tmp_path, free_port):
    import zenoh

    port = free_port
    source = {"kind": "sim", "columns": 512, "rows": 32, "seed": 2, "period_ms": 200}
    proc = start(tmp_path, port, source)
    session = open_test_session(connect=[port])
    try:
        scans = session.declare_subscriber("fk/fk1/lidar/front/scan", zenoh.handlers.FifoChannel(64))
        truth = session.declare_subscriber("fk/fk1/sim/truth/front", zenoh.handlers.FifoChannel(64))
        served = query_info(session, "fk/fk1/lidar/front/info")
        state = VehicleState(
            header=Header(stamp_ns=time.time_ns(), valid=True), x_m=3.0, y_m=-2.0, yaw_rad=0.5
        )
        session.put(topics.stream("sim_pose").format(vehicle="fk1"), state.SerializeToString())
        got, gts = collect(scans, LidarScan, 3, 30), collect(truth, GroundTruth, 3, 30)
        assert len(got) == 3 and len(gts) == 3
        assert {m.metadata_sha256 for m in got} == {hashlib.sha256(served).hexdigest()}
        by_stamp = {g.header.stamp_ns: g for g in gts}
        for m in got:
            labels, _ = convert.truth_arrays(by_stamp[m.header.stamp_ns], (32, 512))
            assert labels[convert.message_to_scan(m).range_mm == 0].max(initial=0) == 0
        assert abs(got[-1].header.stamp_ns - time.time_ns()) < 5e9  # restamped to the wall clock
    finally:
        session.close()
        code, _, err = stop(proc)
    assert code == 0, err[-2000:]


def test_bad_source_is_a_one_line_config_error(tmp_path, free_port):
    source = {"kind": "recording", "path": str(tmp_path / "missing.osf")}
    proc = start(tmp_path, free_port, source)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 2
    lines = [line for line in err.splitlines() if "missing.osf" in line]
    assert lines[-1].endswith("missing.osf: no such file") and "Traceback" not in err
