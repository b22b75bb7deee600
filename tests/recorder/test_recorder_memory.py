"""The recorder's memory per open .rrd file stays bounded.

What rerun-sdk 0.31.4 keeps per open file: a footer index row per chunk (so the batcher's flush tick
matters) and the pages its busy threads freed (so the periodic flush and mimalloc's purge delay matter).
Checked here: each of the three settings reaches rerun. The memory over a long run is measured by
bench/soak.py.
"""

from __future__ import annotations

import subprocess
import sys
from datetime import timedelta

from helpers import REPO

from services.recorder import service
from services.recorder.config import FileSinkConfig, RecorderConfig
from services.recorder.sinks import Sinks


class FakeService:
    def __init__(self) -> None:
        self.closers = []

    def on_close(self, fn) -> None:
        self.closers.append(fn)


class FakeRec:
    """Counts flushes; `fail` makes them raise as rerun does on a timeout."""

    def __init__(self, fail: bool = False) -> None:
        self.flushes, self.fail = [], fail

    def flush(self, timeout_sec: float = 0.0) -> None:
        self.flushes.append(timeout_sec)
        if self.fail:
            raise RuntimeError("flush timed out\nmore detail")


def test_defaults_cut_few_chunks_and_flush_periodically():
    b = RecorderConfig(mounts_file=None).batcher
    assert b.flush_tick_s >= 1.0  # rerun's own 200 ms made ~10x more chunks, each one a footer row
    assert b.flush_every_s is not None and b.flush_every_s <= 30
    native = b.rerun()
    assert native.flush_tick == timedelta(seconds=b.flush_tick_s)
    assert native.flush_num_bytes == b.flush_num_bytes


def test_the_service_hands_the_batcher_config_to_its_recording_stream(tmp_path, monkeypatch):
    seen = {}
    real = service.rr.RecordingStream

    def spy(*args, **kwargs):
        seen.update(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(service.rr, "RecordingStream", spy)
    cfg = RecorderConfig(
        mounts_file=None,
        file={"path": tmp_path / "recording.rrd", "min_free_mb": 0},
        batcher={"flush_tick_s": 3.5},
    )
    svc = FakeService()
    service.open_recording(svc, cfg)
    for close in svc.closers:
        close()
    assert seen["batcher_config"].flush_tick == timedelta(seconds=3.5)


def test_flush_due_flushes_once_per_period_and_counts_failures_with_one_note(tmp_path):
    file = FileSinkConfig(path=tmp_path / "recording.rrd", min_free_mb=0)
    sinks = Sinks(FakeRec(), file, None)
    calls = [sinks.flush_due(t, 10.0) for t in (100.0, 105.0, 110.0, 115.0, 120.5)]
    assert calls == [False, False, True, False, True] and sinks.counters["flushes"] == 2
    assert not sinks.flush_due(200.0, None)  # None: never
    failing = Sinks(FakeRec(fail=True), file, None)
    for t in (0.0, 10.0, 20.0, 30.0):
        failing.flush_due(t, 10.0)
    assert failing.counters["flush_errors"] == 3 and failing.counters["flushes"] == 3
    assert len(failing.notes) == 1 and "flush timed out" in failing.notes[0] and "\n" not in failing.notes[0]


def test_rerun_allocator_starts_with_the_recorders_purge_delay():
    """mimalloc inside rerun reads MIMALLOC_PURGE_DELAY once, when rerun is first imported; importing
    the recorder's service module first must be enough (as `python -m services.recorder.service`)."""
    code = "import services.recorder.service, services.recorder as r; print(r.PURGE_DELAY_SET)"
    env = {"PATH": "/usr/bin:/bin", "MIMALLOC_VERBOSE": "1"}
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120, env=env
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "True"
    assert "option 'purge_delay': 0 " in out.stderr  # what rerun's mimalloc actually runs with


def test_a_timed_out_flush_sheds_until_one_goes_through_again(tmp_path):
    """A starved or stalled writer: rerun holds what it could not write yet, so while a periodic flush
    times out the recorder sheds its large streams (MessageLogger.shedding) and retries every second."""
    file = FileSinkConfig(path=tmp_path / "recording.rrd", min_free_mb=0)
    rec = FakeRec(fail=True)
    sinks = Sinks(rec, file, None)
    assert not sinks.flush_due(0.0, 10.0) and not sinks.behind
    assert sinks.flush_due(10.0, 10.0) and sinks.behind and sinks.counters["behind"] == 1
    assert not sinks.flush_due(10.5, 10.0)  # retried after BEHIND_RETRY_S, not at once
    assert sinks.flush_due(11.0, 10.0) and sinks.behind and sinks.counters["behind"] == 1
    rec.fail = False
    assert sinks.flush_due(12.0, 10.0) and not sinks.behind  # caught up: back to every 10 s
    assert not sinks.flush_due(13.0, 10.0) and sinks.flush_due(22.0, 10.0)
    assert sinks.counters["flush_errors"] == 2 and len(sinks.notes) == 1
