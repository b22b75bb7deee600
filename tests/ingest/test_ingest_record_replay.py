"""`forksense record` and `forksense replay` as real processes on loopback: simulated scans with ground
truth recorded to OSF (labels included), then published again with their original stamps."""

from __future__ import annotations

import json
import subprocess
import sys

import helpers
import numpy as np
import pytest
import yaml
from helpers import REPO, collect, endpoint, free_ports, open_test_session, stop, zenoh_section

from forksense.contracts.messages import GroundTruth, LidarScan
from forksense.lidar import ouster_io
from services.ingest import convert


def forksense(*args, **kw):
    cmd = [sys.executable, "-m", "services.cli", *args]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


@pytest.mark.integration
def test_record_sim_then_replay_with_original_stamps(tmp_path):
    import zenoh

    port, rec_port = free_ports(2)
    source = {"kind": "sim", "columns": 512, "rows": 32, "seed": 4}
    cfg = {"zenoh": zenoh_section(listen=[port]), "sensor": "front", "source": source}
    (tmp_path / "ingest.yaml").write_text(yaml.safe_dump(cfg))
    ingest = forksense("ingest", "--config", str(tmp_path / "ingest.yaml"))
    out = tmp_path / "rec.osf"
    bus = ["--zenoh-connect", endpoint(port), "--zenoh-listen", endpoint(rec_port)]
    try:
        rec = forksense("record", "--out", str(out), "--sensors", "front", "--frames", "4", *bus)
        code, stdout, err = stop_after(rec, 60)
        assert code == 0, err[-2000:]
        summary = json.loads(stdout.strip().splitlines()[-1])
        assert summary["frames"] == {"front": 4} and summary["labelled"] >= 3
    finally:
        code, _, err = stop(ingest, 20)
    assert code == 0, err[-2000:]

    with ouster_io.open_recording(out) as recording:
        scans = [s for _, s in recording]
        assert recording.sensor_names == ["front"]
    assert len(scans) == 4 and all(s.shape == (32, 512) for s in scans)
    labelled = [s for s in scans if s.labels is not None and s.labels.any()]
    assert len(labelled) >= 3
    assert all(s.labels[s.range_mm == 0].max(initial=0) == 0 for s in labelled)  # 0 where no return

    # Replay: the test listens, replay connects; original stamps, labels back on the truth stream.
    replay_port = helpers.free_port()
    session = open_test_session(listen=[replay_port])
    try:
        got_scans = session.declare_subscriber("fk/fk1/lidar/front/scan", zenoh.handlers.FifoChannel(64))
        got_truth = session.declare_subscriber("fk/fk1/sim/truth/front", zenoh.handlers.FifoChannel(64))
        replay = forksense(
            "replay", str(out), "--loop", "--rate", "2", "--zenoh-connect", endpoint(replay_port)
        )
        msgs = collect(got_scans, LidarScan, 6, 20)
        truths = collect(got_truth, GroundTruth, 3, 20)
        code, stdout, err = stop(replay, 20)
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
        return stop(proc, 20)


def test_replay_of_a_broken_file_exits_2(tmp_path, free_port):
    bad = tmp_path / "bad.osf"
    bad.write_bytes(b"\0" * 100)
    proc = forksense("replay", str(bad), "--zenoh-listen", endpoint(free_port))
    code, _, err = stop_after(proc, 30)
    assert code == 2 and f"forksense replay: {bad}" in err


def test_replay_publishes_under_the_given_sensor_name(tmp_path, synthetic_ouster):
    """A recording of a sensor known by its serial is published as `front`: what preprocess reads."""
    import zenoh

    rec = tmp_path / "serial.osf"
    meta = synthetic_ouster.metadata(columns=512, sn=992200000777)
    with ouster_io.OsfWriter(rec, [meta]) as w:
        for k in range(2):
            w.write(0, synthetic_ouster.scan(meta, k, labels=False))
    port = helpers.free_port()
    session = open_test_session(listen=[port])
    try:
        got = session.declare_subscriber("fk/fk1/lidar/front/scan", zenoh.handlers.FifoChannel(16))
        replay = forksense(
            "replay", str(rec), "--loop", "--sensor", "front", "--zenoh-connect", endpoint(port)
        )
        msgs = collect(got, LidarScan, 3, 20)
        code, stdout, err = stop(replay, 20)
    finally:
        session.close()
    assert code == 0, err[-2000:]
    assert len(msgs) == 3 and json.loads(stdout.strip().splitlines()[-1])["published"]["front"] >= 3
