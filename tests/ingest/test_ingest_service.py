"""The ingest service as a real process on loopback: a live sensor over UDP that goes quiet and comes
back, the simulator driven by the vehicle state, the metadata queryable, config errors."""

from __future__ import annotations

import hashlib
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from services.common import topics
from services.common.bus import ZenohSettings, open_session
from services.common.codec import decode
from services.common.messages import GroundTruth, Header, Health, LidarScan, VehicleState
from services.ingest import convert

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(tmp_path, port, source, **extra):
    cfg = {
        "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"], "connect": [], "shm_enabled": False},
        "health_period_ms": 200,
        "sensor": "front",
        "source": source,
        **extra,
    }
    path = tmp_path / "ingest.yaml"
    path.write_text(yaml.safe_dump(cfg))
    cmd = [sys.executable, "-m", "services.ingest.service", "--config", str(path)]
    return subprocess.Popen(cmd, cwd=REPO, stderr=subprocess.PIPE, text=True)


def stop(proc) -> tuple[int, str]:
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return proc.returncode, err


def query_info(session, key, deadline_s=20.0) -> bytes:
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        for reply in session.get(key, timeout=1.0):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
        time.sleep(0.2)
    raise AssertionError(f"no reply on {key}")


def drain(sub, message_type, wait_s):
    out, end = [], time.monotonic() + wait_s
    while time.monotonic() < end:
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.01)
            continue
        out.append(decode(message_type, sample.payload.to_bytes()))
    return out


def collect(sub, message_type, count, deadline_s=10.0):
    out, end = [], time.monotonic() + deadline_s
    while len(out) < count and time.monotonic() < end:
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.01)
            continue
        out.append(decode(message_type, sample.payload.to_bytes()))
    return out


def send_frames(so, meta, frame_ids, udp_port):
    from ouster.sdk import core

    from services.common.lidar import ouster_io

    info = core.SensorInfo(meta)
    fmt = core.PacketFormat(info)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for fid in frame_ids:
            frame = ouster_io.scan_to_frame(so.scan(meta, fid, labels=False), info)
            for packet in core.frame_to_packets(frame, fmt, info.init_id, info.sn):
                sock.sendto(bytes(packet.buf), ("127.0.0.1", udp_port))
            time.sleep(0.1)


@pytest.mark.integration
def test_live_sensor_silence_is_reported_and_recovers(tmp_path, synthetic_ouster):
    import zenoh

    so = synthetic_ouster
    port, udp = free_port(), free_port(socket.SOCK_DGRAM)
    meta = so.metadata(columns=512, port=udp)
    (tmp_path / "meta.json").write_text(meta)
    source = {
        "kind": "ouster",
        "lidar_port": udp,
        "imu_port": free_port(socket.SOCK_DGRAM),
        "metadata_path": str(tmp_path / "meta.json"),
        "timeout_ms": 150,
    }
    proc = start(tmp_path, port, source, silent_after_ms=300)
    session = open_session(ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"], listen=[], shm_enabled=False))
    try:
        scans = session.declare_subscriber("fk/fk1/lidar/front/scan", zenoh.handlers.FifoChannel(64))
        health = session.declare_subscriber("fk/fk1/health/ingest_front", zenoh.handlers.FifoChannel(64))
        served = query_info(session, "fk/fk1/lidar/front/info")
        sha = hashlib.sha256(served).hexdigest()
        send_frames(so, meta, [1, 2, 3], udp)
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
        send_frames(so, meta, [7, 8], udp)
        assert [m.frame_counter for m in collect(scans, LidarScan, 2)] == [7, 8]
        later = drain(health, Health, 0.3)
        assert any(h.status == "running" for h in later)  # recovered (reported before the next gap)
        assert max(h.counters["silent_periods"] for h in later) <= silent_periods + 1
    finally:
        session.close()
        code, err = stop(proc)
    assert code == 0, err[-2000:]


@pytest.mark.integration
def test_sim_source_follows_sim_pose_and_publishes_truth(tmp_path):
    import zenoh

    port = free_port()
    source = {"kind": "sim", "columns": 512, "rows": 32, "seed": 2, "period_ms": 200}
    proc = start(tmp_path, port, source)
    session = open_session(ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"], listen=[], shm_enabled=False))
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
        code, err = stop(proc)
    assert code == 0, err[-2000:]


def test_bad_source_is_a_one_line_config_error(tmp_path):
    source = {"kind": "recording", "path": str(tmp_path / "missing.osf")}
    proc = start(tmp_path, free_port(), source)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 2
    lines = [line for line in err.splitlines() if "missing.osf" in line]
    assert lines[-1].endswith("missing.osf: no such file") and "Traceback" not in err
