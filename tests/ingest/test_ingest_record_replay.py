"""`forksense record` and `forksense replay` as real processes on loopback: simulated scans with ground
truth recorded to OSF (labels included), then published again with their original stamps."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from services.common.bus import ZenohSettings, open_session
from services.common.codec import decode
from services.common.lidar import ouster_io
from services.common.messages import GroundTruth, LidarScan
from services.ingest import convert

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(proc) -> tuple[int, str, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return proc.returncode, out, err


def forksense(*args, **kw):
    cmd = [sys.executable, "-m", "services.cli", *args]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def collect(sub, message_type, count, deadline_s=20.0):
    out, end = [], time.monotonic() + deadline_s
    while len(out) < count and time.monotonic() < end:
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.01)
            continue
        out.append(decode(message_type, sample.payload.to_bytes()))
    return out


@pytest.mark.integration
def test_record_sim_then_replay_with_original_stamps(tmp_path):
    import zenoh

    port = free_port()
    cfg = {"zenoh": {"listen": [f"tcp/127.0.0.1:{port}"], "connect": [], "shm_enabled": False},
           "sensor": "front", "source": {"kind": "sim", "columns": 512, "rows": 32, "seed": 4}}  # fmt: skip
    (tmp_path / "ingest.yaml").write_text(yaml.safe_dump(cfg))
    ingest = forksense("ingest", "--config", str(tmp_path / "ingest.yaml"))
    out = tmp_path / "rec.osf"
    bus = ["--zenoh-connect", f"tcp/127.0.0.1:{port}", "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"]
    try:
        rec = forksense("record", "--out", str(out), "--sensors", "front", "--frames", "4", *bus)
        code, stdout, err = stop_after(rec, 60)
        assert code == 0, err[-2000:]
        summary = json.loads(stdout.strip().splitlines()[-1])
        assert summary["frames"] == {"front": 4} and summary["labelled"] >= 3
    finally:
        code, _, err = stop(ingest)
    assert code == 0, err[-2000:]

    with ouster_io.open_recording(out) as recording:
        scans = [s for _, s in recording]
        assert recording.sensor_names == ["front"]
    assert len(scans) == 4 and all(s.shape == (32, 512) for s in scans)
    labelled = [s for s in scans if s.labels is not None and s.labels.any()]
    assert len(labelled) >= 3
    assert all(s.labels[s.range_mm == 0].max(initial=0) == 0 for s in labelled)  # 0 where no return

    # Replay: the test listens, replay connects; original stamps, labels back on the truth stream.
    port = free_port()
    session = open_session(ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"], connect=[], shm_enabled=False))
    try:
        got_scans = session.declare_subscriber("fk/fk1/lidar/front/scan", zenoh.handlers.FifoChannel(64))
        got_truth = session.declare_subscriber("fk/fk1/sim/truth/front", zenoh.handlers.FifoChannel(64))
        replay = forksense(
            "replay", str(out), "--loop", "--rate", "2", "--zenoh-connect", f"tcp/127.0.0.1:{port}"
        )
        msgs = collect(got_scans, LidarScan, 6)
        truths = collect(got_truth, GroundTruth, 3)
        code, stdout, err = stop(replay)
    finally:
        session.close()
    assert code == 0, err[-2000:]
    by_stamp = {s.stamp_ns: s for s in scans}
    assert len(msgs) == 6 and {m.header.stamp_ns for m in msgs} <= set(by_stamp)
    for m in msgs:
        np.testing.assert_array_equal(
            convert.message_to_scan(m).range_mm, by_stamp[m.header.stamp_ns].range_mm
        )
    for t in truths:
        labels, _ = convert.truth_arrays(t, (32, 512))
        np.testing.assert_array_equal(labels, by_stamp[t.header.stamp_ns].labels)
    assert json.loads(stdout.strip().splitlines()[-1])["published"]["front"] >= 6


def stop_after(proc, timeout_s):
    try:
        out, err = proc.communicate(timeout=timeout_s)
        return proc.returncode, out, err
    except subprocess.TimeoutExpired:
        return stop(proc)


def test_replay_of_a_broken_file_exits_2(tmp_path):
    bad = tmp_path / "bad.osf"
    bad.write_bytes(b"\0" * 100)
    proc = forksense("replay", str(bad), "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}")
    code, _, err = stop_after(proc, 30)
    assert code == 2 and f"forksense replay: {bad}" in err
