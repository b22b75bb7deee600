"""Where a recording goes: rotated .rrd files, a live viewer on 127.0.0.1 over gRPC, or both.

Files rotate by size or by capture time: recording.rrd, recording.001.rrd, recording.002.rrd, ... Each
file is complete on its own (the static data and the blueprint are re-logged into it) and all share one
recording id, so `rerun rrd merge` joins them. An unwritable folder or too little free space is a
`SinkError` (one line) at start; running low on space later pauses the file sink (counted, noted on
recorder/log) and resumes in a fresh file when space is back. With `file.keep_mb` the series is a ring:
its oldest files are deleted when a new file starts and they are over that size together, and on a full
disk before the sink pauses (counted as `deleted`, logged). The pipeline never waits on any of it.
"""

from __future__ import annotations

import contextlib
import logging
import re
import shutil
import subprocess
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

from forksense.paths import rerun_cli
from services.recorder.config import FileSinkConfig, GrpcSinkConfig

log = logging.getLogger("forksense")
MIB = 1 << 20
FLUSH_TIMEOUT_S = 2.0  # a periodic flush that takes longer (a stalled live viewer) is counted, not waited on
BEHIND_RETRY_S = 1.0  # while a flush times out, the next one is tried this soon


class SinkError(RuntimeError):
    """A sink that cannot be opened. The message is one line naming the path or url."""


def rotated_path(path: Path, index: int) -> Path:
    """recording.rrd for index 0, then recording.001.rrd, recording.002.rrd, ..."""
    return path if index == 0 else path.with_name(f"{path.stem}.{index:03d}{path.suffix}")


def series(path: Path) -> list[tuple[int, Path]]:
    """(index, file) of every file of `path`'s rotated series in its folder, oldest first: recording.rrd
    is 0, recording.NNN.rrd is NNN. Indexes only go up (a new run starts after the highest one), so
    their order is the order the files were started in; modification times are not (rerun finishes a
    file's footer after the next file has started)."""
    pattern = re.compile(rf"{re.escape(path.stem)}(?:\.(\d{{3,}}))?{re.escape(path.suffix)}")
    folder = path.parent if str(path.parent) else Path(".")
    found = []
    with contextlib.suppress(FileNotFoundError):
        for p in folder.iterdir():
            if m := pattern.fullmatch(p.name):
                found.append((int(m.group(1) or 0), p))
    return sorted(found)


def free_mb(folder: Path) -> float:
    return shutil.disk_usage(folder).free / MIB


def check_writable(path: Path, min_free_mb: float) -> None:
    """Fail early, in one line, on a folder that cannot be created or written, or a disk that is full."""
    folder = path.parent if str(path.parent) else Path(".")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".{path.name}.probe"
        probe.write_bytes(b"x")
        probe.unlink()
    except OSError as exc:
        raise SinkError(f"{path}: cannot write recordings there: {exc.strerror or exc}") from None
    free = free_mb(folder)
    if free < min_free_mb:
        raise SinkError(f"{path}: only {free:.0f} MiB free, below min_free_mb={min_free_mb:g}")


def rerun_executable() -> str:
    """rerun-sdk's own binary: the `rerun` script beside the interpreter is a Python wrapper that runs it
    as a child, which stays behind, orphaned, when the wrapper alone is stopped."""
    found = rerun_cli()
    if found is None:
        raise SinkError("rerun executable not found (needed for grpc.mode=serve)")
    return str(found)


def start_proxy(cfg: GrpcSinkConfig, wait_s: float = 10.0) -> subprocess.Popen:
    """`rerun --serve-grpc` bound to 127.0.0.1 (the SDK's serve_grpc binds 0.0.0.0 on 0.31.4)."""
    cmd = [rerun_executable(), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(cfg.port)]
    cmd += ["--server-memory-limit", cfg.memory_limit]
    # own process group: rerun leaves a child behind when only its first process is signalled
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            err = (proc.stderr.read() if proc.stderr else "").strip().splitlines()
            raise SinkError(
                f"rerun --serve-grpc on port {cfg.port} exited: {err[-1] if err else proc.returncode}"
            )
        if port_open(cfg.port):
            return proc
        time.sleep(0.1)
    proc.kill()
    raise SinkError(f"rerun --serve-grpc did not listen on 127.0.0.1:{cfg.port} within {wait_s:g} s")


def port_open(port: int) -> bool:
    import socket

    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


class Sinks:
    """Owns the recording stream's sinks. `on_new_file` re-logs the static data into each new file."""

    def __init__(
        self,
        rec: rr.RecordingStream,
        file: FileSinkConfig | None,
        grpc: GrpcSinkConfig | None,
        blueprint: rrb.Blueprint | None = None,
        on_new_file: Callable[[], None] | None = None,
    ) -> None:
        self.rec, self.file, self.grpc, self.blueprint = rec, file, grpc, blueprint
        self.on_new_file = on_new_file or (lambda: None)
        self.counters: Counter[str] = Counter()
        self.index = 0
        self.paths: list[Path] = []
        self.paused = False
        self.notes: list[str] = []  # for recorder/log: the caller drains and logs them
        self._short_noted = False  # make_room said once that deleting would not be enough
        self._proxy: subprocess.Popen | None = None
        self._file_start_s: float | None = None
        self._last_check_s: float | None = None
        self._last_retry_s = float("-inf")
        self._last_flush_s: float | None = None
        # rerun's writer is behind: the last periodic flush timed out. The recorder sheds its multi-MB
        # streams until a flush (every BEHIND_RETRY_S meanwhile) goes through again.
        self.behind = False

    @property
    def current(self) -> Path | None:
        return self.paths[-1] if self.paths else None

    @property
    def proxy_pid(self) -> int | None:
        """The `rerun --serve-grpc` child (grpc.mode: serve), while it runs."""
        return self._proxy.pid if self._proxy is not None else None

    @property
    def active(self) -> bool:
        """False while nothing would receive data (file paused and no live viewer): skip logging."""
        return not self.paused or self.grpc is not None

    def open(self) -> None:
        if self.file is not None:
            check_writable(self.file.path, self.file.min_free_mb)
        if self.grpc is not None and self.grpc.mode == "serve":
            self._proxy = start_proxy(self.grpc)
        elif self.grpc is not None and not port_open(self.grpc.port):
            # rerun would block 5 s in set_sinks and then fail every flush: say so at start instead
            raise SinkError(
                f"{self.grpc.url}: no viewer or proxy listening (start `rerun --serve-grpc --bind 127.0.0.1"
                f" --port {self.grpc.port}` first, or set grpc.mode: serve)"
            )
        if self.file is not None:  # after every file of the series there is (an earlier run's, a crash's)
            self.index = self._free_index(max((i + 1 for i, _ in series(self.file.path)), default=0))
        self._attach(rotated_path(self.file.path, self.index) if self.file is not None else None)
        self.prune()

    def _free_index(self, start: int) -> int:
        """The first index from `start` whose file does not exist yet: a recorder restarted after a crash
        (or a second run into the same folder) goes on in recording.001.rrd, ... and never truncates a
        recording it or another run wrote before."""
        assert self.file is not None
        index = start
        while rotated_path(self.file.path, index).exists():
            index += 1
        return index

    def _attach(self, path: Path | None) -> None:
        sinks: list[rr.FileSink | rr.GrpcSink] = []
        if path is not None:
            sinks.append(rr.FileSink(str(path)))
            self.paths.append(path)
            self.counters["files"] += 1
        if self.grpc is not None:
            sinks.append(rr.GrpcSink(self.grpc.url))
        self.rec.set_sinks(*sinks)
        if self.blueprint is not None:  # once per file (~60 kB), active and default
            self.rec.send_blueprint(self.blueprint)
        self._file_start_s = None
        self.on_new_file()

    def tick(self, capture_s: float) -> None:
        """Called with each message's capture time: rotate, pause or resume the file sink as needed."""
        f = self.file
        if f is None:
            return
        if self._file_start_s is None:
            self._file_start_s = capture_s
        if self._last_check_s is not None and abs(capture_s - self._last_check_s) < f.check_period_s:
            return
        self._last_check_s = capture_s
        low = free_mb(f.path.parent) < f.min_free_mb and not self.make_room()
        if low and not self.paused:
            self._pause(f"disk below min_free_mb={f.min_free_mb:g} at {f.path.parent}: file sink paused")
        elif self.paused and not low:
            self.rotate()
        elif not self.paused and self._due(capture_s):
            self.rotate()

    def _due(self, capture_s: float) -> bool:
        f = self.file
        assert f is not None and self.current is not None
        size_mb = _size(self.current) / MIB
        by_size = f.rotate_mb is not None and size_mb >= f.rotate_mb
        by_time = f.rotate_s is not None and capture_s - (self._file_start_s or capture_s) >= f.rotate_s
        return by_size or by_time

    def rotate(self) -> None:
        assert self.file is not None
        self.index = self._free_index(self.index + 1)
        resumed, self.paused = self.paused, False
        self._attach(rotated_path(self.file.path, self.index))
        self.counters["rotations"] += 1
        if resumed:
            self.notes.append(f"disk has room again: file sink resumed in {self.current}")
        self.prune()

    def prune(self) -> None:
        """file.keep_mb: delete the series' oldest files, never the one being written, while all of them
        together are larger."""
        f = self.file
        if f is None or f.keep_mb is None:
            return
        files = [p for _, p in series(f.path)]
        sizes = {p: _size(p) for p in files}
        total = sum(sizes.values())
        for p in files:
            if total <= f.keep_mb * MIB:
                break
            if p != self.current and self._delete(p, f"over keep_mb={f.keep_mb:g}"):
                total -= sizes[p]

    def make_room(self) -> bool:
        """On a disk below min_free_mb, with file.keep_mb set: delete the series' oldest files until there
        is room. Never the one being written nor the newest finished one, and nothing at all when
        deleting every other file would not make the room (a disk that something else filled keeps
        the recordings; the sink pauses). True if there is room now."""
        f = self.file
        if f is None or f.keep_mb is None:
            return False
        folder = f.path.parent
        free = free_mb(folder)
        if free >= f.min_free_mb:
            return True
        finished = [p for _, p in series(f.path) if p != self.current or self.paused]
        deletable = finished[:-1]  # the newest finished file is kept
        sizes = {p: _size(p) for p in deletable}
        if free + sum(sizes.values()) / MIB < f.min_free_mb:
            if not self._short_noted:
                self._short_noted = True
                self.notes.append(
                    f"retention: {free:.0f} MiB free, deleting {len(deletable)} older recordings "
                    f"({sum(sizes.values()) / MIB:.0f} MiB) would not reach min_free_mb={f.min_free_mb:g}: "
                    "nothing deleted"
                )
            return False
        self._short_noted = False
        for p in deletable:
            if free_mb(folder) >= f.min_free_mb:
                break
            self._delete(p, f"disk below min_free_mb={f.min_free_mb:g}")
        return free_mb(folder) >= f.min_free_mb

    def _delete(self, path: Path, why: str) -> bool:
        size = _size(path)
        try:
            path.unlink()
        except FileNotFoundError:
            return True  # somebody else removed it: it no longer counts
        except OSError as exc:
            self.counters["delete_errors"] += 1
            self.notes.append(f"retention: cannot delete {path}: {exc.strerror or exc}")
            return False
        self.counters["deleted"] += 1
        log.info("retention: deleted %s (%.1f MiB, %s)", path, size / MIB, why)
        return True

    def retry(self, now_s: float) -> None:
        """While paused with nothing to write to, no message reaches tick(): the loop calls this with a
        monotonic clock instead, so the file sink still resumes when space is back."""
        f = self.file
        if not self.paused or f is None or now_s - self._last_retry_s < f.check_period_s:
            return
        self._last_retry_s = now_s
        if free_mb(f.path.parent) >= f.min_free_mb or self.make_room():
            self.rotate()

    def flush_due(self, now_s: float, every_s: float | None) -> bool:
        """Flush rerun's pipeline (batcher, file writer, viewer) every `every_s` seconds of `now_s`
        (monotonic). Between flushes rerun's threads never idle, and its allocator keeps what they
        freed; with the flushes the recorder's RSS stays flat."""
        if every_s is None:
            return False
        if self._last_flush_s is None or now_s < self._last_flush_s:
            self._last_flush_s = now_s
        if now_s - self._last_flush_s < (min(every_s, BEHIND_RETRY_S) if self.behind else every_s):
            return False
        self._last_flush_s = now_s
        try:
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except RuntimeError as exc:  # timed out (a slow live viewer, a starved writer) or a sink failed
            self.counters["flush_errors"] += 1
            if self.counters["flush_errors"] == 1:
                self.notes.append(f"periodic flush: {str(exc).splitlines()[0]} (counted as flush_errors)")
            if not self.behind:
                self.counters["behind"] += 1  # times the recorder began shedding
            self.behind = True
        else:
            self.behind = False
        self.counters["flushes"] += 1
        return True

    def _pause(self, note: str) -> None:
        self.paused = True
        self.counters["sink_errors"] += 1
        self.notes.append(note)
        # Keep the live viewer if there is one; otherwise detach so nothing piles up in memory.
        self.rec.set_sinks(*([rr.GrpcSink(self.grpc.url)] if self.grpc is not None else []))

    def close(self) -> None:
        try:
            self.rec.flush()
        except RuntimeError as exc:  # e.g. the live viewer went away: the files are still complete
            self.counters["sink_errors"] += 1
            self.notes.append(f"flush at close: {str(exc).splitlines()[0]}")
        self.rec.disconnect()
        if self._proxy is not None:
            _stop_group(self._proxy)
            self._proxy = None


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except FileNotFoundError:
        return 0


def _stop_group(proc: subprocess.Popen) -> None:
    """SIGTERM the process group, SIGKILL it after 5 s."""
    import os
    import signal

    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    except ProcessLookupError:
        pass
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)  # whatever the group left behind
