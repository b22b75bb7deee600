"""Sinks: rotation (each file complete), clear errors at start, pause/resume on a full disk, loopback only."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time

import numpy as np
import pytest
import rerun as rr
from helpers import stop_all
from pydantic import ValidationError

from services.recorder import blueprint, rr_log, sample, snapshot
from services.recorder.config import FileSinkConfig, GrpcSinkConfig, RecorderConfig
from services.recorder.sinks import (
    SinkError,
    Sinks,
    check_writable,
    port_open,
    rerun_executable,
    rotated_path,
)

T0 = sample.T0_NS


def make_sinks(file_cfg, grpc_cfg=None):
    rec = rr.RecordingStream("forksense_test", recording_id="rot")
    sinks = Sinks(rec, file_cfg, grpc_cfg, blueprint.build(["front"]), lambda: rr_log.log_static(rec, {}))
    sinks.open()
    return rec, sinks


def log_seconds(rec, sinks, seconds, hz=10, start_s=0.0):
    xyz = np.zeros((100, 3), np.float32)
    for i in range(int(seconds * hz)):
        stamp = T0 + int((start_s + i / hz) * 1e9)
        rr_log.set_time(rec, stamp, i)
        sinks.tick(stamp * 1e-9)
        rr_log.log_points(rec, "front", xyz, np.zeros(100, np.uint8))


def test_rotated_names():
    p = rotated_path
    from pathlib import Path

    assert [p(Path("d/recording.rrd"), i).name for i in (0, 1, 12)] == [
        "recording.rrd",
        "recording.001.rrd",
        "recording.012.rrd",
    ]


def test_rotation_by_capture_time_gives_complete_files(tmp_path):
    cfg = FileSinkConfig(path=tmp_path / "rec" / "recording.rrd", rotate_mb=None, rotate_s=1.0, min_free_mb=0)
    cfg.check_period_s = 0.2
    rec, sinks = make_sinks(cfg)
    log_seconds(rec, sinks, 3.0)
    sinks.close()
    names = sorted(p.name for p in (tmp_path / "rec").glob("*.rrd"))
    assert names == ["recording.001.rrd", "recording.002.rrd", "recording.rrd"]
    assert sinks.counters["rotations"] == 2
    total = 0
    for path in sinks.paths:
        ent = snapshot.read(path)
        assert "/" in ent, f"{path.name} lacks the static class table"
        total += len(ent["/vehicle/points/front"])
    assert total == 30  # nothing lost at the seams
    merged = snapshot.read(sinks.paths)["/vehicle/points/front"]
    assert [r.seq for r in merged] == list(range(30))


def test_a_restarted_recorder_never_truncates_an_earlier_recording(tmp_path):
    cfg = FileSinkConfig(path=tmp_path / "recording.rrd", rotate_mb=None, rotate_s=1.0, min_free_mb=0)
    cfg.check_period_s = 0.2
    rec, sinks = make_sinks(cfg)  # the run before a crash: recording.rrd and, rotated, .001
    log_seconds(rec, sinks, 1.5)
    sinks.close()
    rec.disconnect()
    before = {p.name: p.read_bytes() for p in tmp_path.glob("*.rrd")}
    assert sorted(before) == ["recording.001.rrd", "recording.rrd"]
    rec, sinks = make_sinks(cfg)  # restarted: goes on after the files that exist
    log_seconds(rec, sinks, 1.5, start_s=10.0)
    sinks.close()
    rec.disconnect()
    assert [p.name for p in sinks.paths] == ["recording.002.rrd", "recording.003.rrd"]
    assert {n: (tmp_path / n).read_bytes() for n in before} == before  # untouched
    merged = snapshot.read(sorted(tmp_path.glob("*.rrd")))["/vehicle/points/front"]
    assert len(merged) == 30


def test_rotation_by_size(tmp_path):
    cfg = FileSinkConfig(path=tmp_path / "recording.rrd", rotate_mb=0.3, min_free_mb=0, check_period_s=0.1)
    rec, sinks = make_sinks(cfg)
    xyz = np.random.default_rng(0).normal(size=(5000, 3)).astype(np.float32)
    for i in range(20):
        rr_log.set_time(rec, T0 + i * 100_000_000, i)
        sinks.tick((T0 + i * 100_000_000) * 1e-9)
        rr_log.log_points(rec, "front", xyz, np.zeros(5000, np.uint8))
        rec.flush()  # make the file size visible to the size check in this short test
    sinks.close()
    assert sinks.counters["rotations"] >= 2
    assert all(p.stat().st_size >= 0.3 * 2**20 for p in sinks.paths[:-1])  # rotated once past the size
    assert sum(len(snapshot.read(p)["/vehicle/points/front"]) for p in sinks.paths) == 20


def test_unwritable_folder_is_a_one_line_error(tmp_path):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("a file where the folder should be")
    with pytest.raises(SinkError) as err:
        check_writable(blocker / "recording.rrd", 0)
    assert str(blocker) in str(err.value) and "\n" not in str(err.value)


def test_too_little_free_space_is_an_error_at_start(tmp_path):
    cfg = FileSinkConfig(path=tmp_path / "recording.rrd", min_free_mb=1e12)
    rec = rr.RecordingStream("t")
    with pytest.raises(SinkError, match="MiB free, below min_free_mb"):
        Sinks(rec, cfg, None).open()


def test_full_disk_during_the_run_pauses_then_resumes_in_a_new_file(tmp_path):
    cfg = FileSinkConfig(path=tmp_path / "recording.rrd", rotate_mb=None, min_free_mb=0, check_period_s=0.1)
    rec, sinks = make_sinks(cfg)
    log_seconds(rec, sinks, 1.0)
    cfg.min_free_mb = 1e12  # the disk "fills up"
    log_seconds(rec, sinks, 0.5, start_s=1.0)
    assert sinks.paused and not sinks.active
    assert sinks.counters["sink_errors"] == 1 and "file sink paused" in sinks.notes[0]
    cfg.min_free_mb = 0  # space is back
    log_seconds(rec, sinks, 1.0, start_s=2.0)
    sinks.close()
    assert not sinks.paused and [p.name for p in sinks.paths] == ["recording.rrd", "recording.001.rrd"]
    assert "/" in snapshot.read(sinks.paths[1])
    assert "resumed in" in sinks.notes[-1]


def test_paused_without_messages_resumes_through_retry(tmp_path):
    cfg = FileSinkConfig(path=tmp_path / "recording.rrd", rotate_mb=None, min_free_mb=0, check_period_s=1.0)
    rec, sinks = make_sinks(cfg)
    cfg.min_free_mb = 1e12
    log_seconds(rec, sinks, 0.2)
    assert sinks.paused and not sinks.active
    cfg.min_free_mb = 0
    sinks.retry(100.0)
    assert not sinks.paused and sinks.current.name == "recording.001.rrd"
    sinks.retry(100.5)  # not paused: nothing happens
    sinks.close()
    assert sinks.counters["rotations"] == 1


def test_live_viewer_must_be_on_loopback():
    with pytest.raises(ValidationError, match="127.0.0.1"):
        GrpcSinkConfig(url="rerun+http://10.0.0.5:9876/proxy")
    with pytest.raises(ValidationError, match="no sink"):
        RecorderConfig(file=None, grpc=None)
    assert GrpcSinkConfig(url="rerun+http://localhost:9999/proxy").port == 9999


def test_connect_mode_without_a_listener_is_an_error_at_start(tmp_path, free_port):
    grpc = GrpcSinkConfig(mode="connect", url=f"rerun+http://127.0.0.1:{free_port}/proxy")
    rec = rr.RecordingStream("t")
    with pytest.raises(SinkError, match="no viewer or proxy listening"):
        Sinks(rec, None, grpc).open()


@pytest.mark.integration
def test_served_proxy_listens_on_loopback_only_and_file_gets_the_same_data(tmp_path, free_port):
    port = free_port
    grpc = GrpcSinkConfig(mode="serve", url=f"rerun+http://127.0.0.1:{port}/proxy", memory_limit="64MiB")
    rec, sinks = make_sinks(FileSinkConfig(path=tmp_path / "recording.rrd", min_free_mb=0), grpc)
    try:
        listening = subprocess.run(["ss", "-ltn"], capture_output=True, text=True).stdout
        lines = [line for line in listening.splitlines() if f":{port} " in line]
        assert lines and all("127.0.0.1:" in line for line in lines), lines
        import psutil

        proxy = psutil.Process(sinks.proxy_pid)
        group = [proxy, *proxy.children(recursive=True)]  # the binary itself, no wrapper and child
        assert [q.name() for q in group] == ["rerun"]
        log_seconds(rec, sinks, 0.5)
    finally:
        sinks.close()
    assert sinks._proxy is None and not any(q.is_running() for q in group)
    assert len(snapshot.read(tmp_path / "recording.rrd")["/vehicle/points/front"]) == 5


@pytest.mark.integration
def test_connect_mode_streams_to_a_listening_viewer(tmp_path, free_port):
    """`rerun --save` stands in for the viewer: it listens on 127.0.0.1 and writes what it receives."""
    port = free_port
    live = tmp_path / "live.rrd"
    cmd = [rerun_executable(), "--save", str(live), "--bind", "127.0.0.1", "--port", str(port)]
    viewer = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 15
        while not port_open(port):
            assert viewer.poll() is None and time.monotonic() < deadline, "rerun --save did not listen"
            time.sleep(0.1)
        grpc = GrpcSinkConfig(mode="connect", url=f"rerun+http://127.0.0.1:{port}/proxy")
        rec, sinks = make_sinks(FileSinkConfig(path=tmp_path / "recording.rrd", min_free_mb=0), grpc)
        log_seconds(rec, sinks, 0.5)
        sinks.close()
        deadline = time.monotonic() + 10
        while len(snapshot.read(live).get("/vehicle/points/front", [])) < 5 and time.monotonic() < deadline:
            time.sleep(0.2)
    finally:
        stop_all([viewer])
        with contextlib.suppress(ProcessLookupError):
            os.killpg(viewer.pid, signal.SIGKILL)  # rerun leaves a child behind otherwise
    assert len(snapshot.read(live)["/vehicle/points/front"]) == 5
    assert len(snapshot.read(tmp_path / "recording.rrd")["/vehicle/points/front"]) == 5


def log_big(rec, sinks, n, start=0, points=5000):
    xyz = np.random.default_rng(start).normal(size=(points, 3)).astype(np.float32)
    for i in range(start, start + n):
        rr_log.set_time(rec, T0 + i * 100_000_000, i)
        sinks.tick((T0 + i * 100_000_000) * 1e-9)
        rr_log.log_points(rec, "front", xyz, np.zeros(points, np.uint8))
        rec.flush()  # file sizes visible to the size checks in a short test


def series_mb(folder):
    return sum(p.stat().st_size for p in folder.glob("*.rrd")) / 2**20


def test_keep_mb_must_hold_at_least_one_file():
    with pytest.raises(ValidationError, match=r"keep_mb \(150\) must be at least 2 x rotate_mb"):
        FileSinkConfig(rotate_mb=100, keep_mb=150)  # the file that just rotated would be deleted
    assert FileSinkConfig(rotate_mb=100, keep_mb=200).keep_mb == 200
    assert FileSinkConfig(rotate_mb=None, keep_mb=50).keep_mb == 50  # rotation by time only


def test_keep_mb_deletes_the_oldest_files_as_new_ones_start(tmp_path):
    cfg = FileSinkConfig(path=tmp_path / "recording.rrd", rotate_mb=0.3, keep_mb=0.7, min_free_mb=0)
    cfg.check_period_s = 0.1
    (tmp_path / "other.rrd").write_bytes(b"x" * 2**20)  # not of this series: never touched
    rec, sinks = make_sinks(cfg)
    log_big(rec, sinks, 40)
    sinks.close()
    kept = sorted(p.name for p in tmp_path.glob("recording*.rrd"))
    assert sinks.counters["rotations"] >= 5 and sinks.counters["deleted"] >= 3
    assert sinks.counters["deleted"] + len(kept) == len(sinks.paths)
    assert kept == sorted(p.name for p in sinks.paths[-len(kept) :])  # the newest are kept
    assert sinks.current.exists() and (tmp_path / "other.rrd").stat().st_size == 2**20
    assert series_mb(tmp_path) - 1 <= 0.7 + 0.3 + 0.1  # the budget, and the file being written
    for p in tmp_path.glob("recording*.rrd"):
        assert len(snapshot.read(p)["/vehicle/points/front"]) >= 1  # what is kept is complete


def test_a_restarted_recorder_prunes_what_earlier_runs_left(tmp_path):
    cfg = FileSinkConfig(path=tmp_path / "recording.rrd", rotate_mb=0.3, min_free_mb=0, check_period_s=0.1)
    rec, sinks = make_sinks(cfg)  # no retention: every file kept
    log_big(rec, sinks, 20)
    sinks.close()
    rec.disconnect()
    before = list(sinks.paths)  # in the order they were started
    assert len(before) >= 3 and sorted(tmp_path.glob("recording*.rrd")) == sorted(before)
    cfg.keep_mb = before[-1].stat().st_size / 2**20 + 0.2  # the newest earlier file and a new one
    rec, sinks = make_sinks(cfg)
    sinks.close()
    left = set(tmp_path.glob("recording*.rrd"))
    assert left == {before[-1], sinks.current}  # the newest earlier file and the new one
    assert sinks.counters["deleted"] == len(before) - 1


def test_a_new_run_starts_after_the_highest_index_so_age_follows_index(tmp_path):
    from services.recorder.sinks import series

    for name in ("recording.002.rrd", "recording.007.rrd", "recording.rrd", "recording.x.rrd", "other.rrd"):
        (tmp_path / name).write_bytes(b"")
    assert [(i, p.name) for i, p in series(tmp_path / "recording.rrd")] == [
        (0, "recording.rrd"),
        (2, "recording.002.rrd"),
        (7, "recording.007.rrd"),
    ]
    cfg = FileSinkConfig(path=tmp_path / "recording.rrd", min_free_mb=0)
    rec, sinks = make_sinks(cfg)
    sinks.close()
    assert sinks.current.name == "recording.008.rrd"  # not the free 001 before the newest


def test_on_a_full_disk_retention_makes_room_before_the_sink_pauses(tmp_path, monkeypatch):
    from services.recorder import sinks as sinks_mod

    disk_mb = 1.2  # a small disk that holds only what is in the folder
    monkeypatch.setattr(sinks_mod, "free_mb", lambda folder: disk_mb - series_mb(tmp_path))
    cfg = FileSinkConfig(path=tmp_path / "recording.rrd", rotate_mb=0.3, min_free_mb=0.2, check_period_s=0.1)
    rec, sinks = make_sinks(cfg)
    log_big(rec, sinks, 30)  # without retention the disk fills and the sink pauses
    assert sinks.paused and sinks.counters["sink_errors"] == 1 and sinks.counters["deleted"] == 0
    sinks.close()
    rec.disconnect()
    for p in tmp_path.glob("*.rrd"):
        p.unlink()
    cfg.keep_mb = 10.0  # larger than the disk: only the free space limits the series now
    rec, sinks = make_sinks(cfg)
    log_big(rec, sinks, 60)
    sinks.close()
    assert not sinks.paused and sinks.counters["sink_errors"] == 0 and sinks.counters["deleted"] >= 2
    assert sinks.current.exists() and series_mb(tmp_path) <= disk_mb


def test_retention_deletes_nothing_where_deleting_cannot_make_the_room(tmp_path, monkeypatch):
    from services.recorder import sinks as sinks_mod

    earlier = [tmp_path / n for n in ("recording.rrd", "recording.001.rrd", "recording.002.rrd")]
    for p in earlier:
        p.write_bytes(b"x" * 2**20)
    cfg = FileSinkConfig(path=tmp_path / "recording.rrd", rotate_mb=1, keep_mb=100, min_free_mb=0)
    rec, sinks = make_sinks(cfg)
    assert sinks.current.name == "recording.003.rrd"
    cfg.min_free_mb = 10.0
    monkeypatch.setattr(sinks_mod, "free_mb", lambda folder: 1.0)  # a disk that something else filled
    assert sinks.make_room() is False and sinks.make_room() is False
    assert sinks.counters["deleted"] == 0 and all(p.exists() for p in earlier)
    assert sum("would not reach min_free_mb" in n for n in sinks.notes) == 1  # said once
    # where it can: the oldest go until there is room, the newest finished file stays
    monkeypatch.setattr(sinks_mod, "free_mb", lambda folder: 8.5 + sum(not p.exists() for p in earlier))
    assert sinks.make_room() is True
    assert [p.exists() for p in earlier] == [False, False, True] and sinks.current.exists()
    assert sinks.counters["deleted"] == 2
    sinks.close()
