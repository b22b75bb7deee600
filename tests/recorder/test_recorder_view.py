"""`forksense view`: recordings pushed into rerun's gRPC proxy with the forksense layout and the web viewer
beside it, both on 127.0.0.1 only, both stopped with their groups at the end."""

from __future__ import annotations

import subprocess
import sys
import urllib.request

import numpy as np
import psutil
import pytest
import rerun as rr

from forksense.paths import REPO_ROOT
from services.recorder import rr_log, view
from services.recorder.sinks import SinkError


def small_recording(path):
    rec = rr.RecordingStream("forksense")
    rec.save(str(path))
    rr_log.log_static(rec, {}, None, (-0.6, 2.3, 1.2))
    rr_log.set_time(rec, 1_765_000_000_000_000_000, 1)
    xyz = np.array([[5.0, 0.0, 1.0], [6.0, 1.0, 0.0]], dtype=np.float32)
    rr_log.log_points(rec, "front", xyz, np.array([3, 5], dtype=np.uint8))
    rr_log.log_label_image(rec, "front", np.zeros((4, 8), np.uint8))
    rec.flush()
    rec.disconnect()
    return path


def test_the_layout_follows_what_the_recording_holds(tmp_path):
    rrd = small_recording(tmp_path / "recording.rrd")
    saved = tmp_path / "layout.rbl"
    view.layout_of([rrd]).save("forksense", str(saved))
    from test_recorder_blueprint import views_in

    images = {origin for kind, origin in views_in(saved) if kind == "2D"}
    assert images == {"images/front/labels"}  # one sensor, one image kind: no empty views


@pytest.mark.integration
def test_view_serves_on_loopback_only_and_leaves_nothing_behind(tmp_path):
    rrd = small_recording(tmp_path / "recording.rrd")
    with view.serve([rrd]) as (url, ports, pids):
        socks = {
            (c.laddr.ip, c.laddr.port)
            for c in psutil.net_connections(kind="tcp")
            if c.pid in pids and c.status == psutil.CONN_LISTEN
        }
        assert socks == {("127.0.0.1", p) for p in ports}, socks
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200
        assert all(psutil.Process(p).name() == "rerun" for p in pids)
    assert not any(psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE for p in pids)
    with pytest.raises(SinkError, match="no such recording"):
        with view.serve([tmp_path / "absent.rrd"]):
            pass


@pytest.mark.parametrize("content", [None, b"not an rrd at all"])
def test_view_of_a_missing_or_foreign_file_is_one_line(tmp_path, content):
    path = tmp_path / "x.rrd"
    if content is not None:
        path.write_bytes(content)
    cmd = [sys.executable, "-m", "services.cli", "view", str(path), "--duration", "1"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=REPO_ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and str(path) in r.stderr, r.stderr
