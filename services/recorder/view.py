"""`forksense view FILE.rrd...`: recordings in rerun's web viewer, served on 127.0.0.1 only.

Not `rerun --serve-web FILE.rrd` nor `rerun --serve-grpc FILE.rrd`: rerun 0.31.4 keeps a core at 100 %
in those forms, viewer or not (a thread polls LogReceiverSet::is_empty). Here the idle form: a gRPC
proxy (`rerun --serve-grpc --bind 127.0.0.1`, sinks.start_proxy) that this process fills with the files
(rerun's own reader, the recording id of the files, so the parts of a rotated series join) and the
forksense layout for the sensors and images they hold (a file's own layout does not travel through
rerun-sdk's reader), and `rerun --serve-web --bind 127.0.0.1 URL` for the viewer's page. A web viewer
that is served an .rrd over HTTP instead loaded it in 0.31.4 only a few hundred bytes a minute in
headless Chromium. Both rerun processes idle, each in a process group of its own at nice 19, stopped
with their group at the end.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from urllib.parse import quote

from services.recorder import blueprint
from services.recorder.config import GrpcSinkConfig
from services.recorder.sinks import SinkError, _stop_group, port_open, rerun_executable, start_proxy

LOOPBACK = "127.0.0.1"
GRPC_PORT, WEB_PORT = 9876, 9090  # rerun's defaults where free


def free_port(preferred: int, taken: Sequence[int] = ()) -> int:
    import socket

    for port in (preferred, 0):
        if port in taken:
            continue
        with socket.socket() as s:
            try:
                s.bind((LOOPBACK, port))
            except OSError:
                continue
            return int(s.getsockname()[1])
    raise SinkError("no free port on 127.0.0.1")


def web_url(web_port: int, grpc_url: str) -> str:
    return f"http://{LOOPBACK}:{web_port}/?url={quote(grpc_url, safe='')}"


def layout_of(paths: Sequence[Path]) -> blueprint.rrb.Blueprint:
    """The forksense layout for the sensors and image kinds the recordings hold."""
    import rerun as rr

    entities = {c.entity_path for p in paths for c in rr.recording.load_recording(str(p)).chunks()}
    sensors = sorted({e.split("/")[2] for e in entities if e.startswith("/images/")})
    kinds = [k for k in blueprint.IMAGE_KINDS if any(f"/images/{s}/{k}" in entities for s in sensors)]
    return blueprint.build(sensors, kinds)


def push(paths: Sequence[Path], grpc_url: str) -> None:
    """Send the recordings and their layout to the proxy at `grpc_url` (it keeps them for viewers)."""
    import rerun as rr

    first = rr.recording.load_recording(str(paths[0]))
    rec = rr.RecordingStream(first.application_id(), recording_id=first.recording_id())
    rec.connect_grpc(grpc_url)
    for path in paths:
        rec.send_recording(first if path == paths[0] else rr.recording.load_recording(str(path)))
    rec.send_blueprint(layout_of(paths))
    rec.flush(timeout_sec=60)
    rec.disconnect()


def start_web_viewer(grpc_url: str, port: int, wait_s: float = 10.0) -> subprocess.Popen:
    """`rerun --serve-web --bind 127.0.0.1` of the viewer's page, pointed at `grpc_url` (no data itself)."""
    cmd = ["nice", "-n", "19", rerun_executable(), "--serve-web", "--bind", LOOPBACK]
    cmd += ["--web-viewer-port", str(port), grpc_url]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SinkError(f"rerun --serve-web on port {port} exited with {proc.returncode}")
        if port_open(port):
            return proc
        time.sleep(0.05)
    _stop_group(proc)
    raise SinkError(f"rerun --serve-web did not listen on {LOOPBACK}:{port} within {wait_s:g} s")


@contextlib.contextmanager
def serve(paths: Sequence[Path]) -> Iterator[tuple[str, list[int], list[int]]]:
    """Serve the recordings: yields (URL to open, [web port, gRPC port], rerun pids); stops both after."""
    missing = [p for p in paths if not Path(p).is_file()]
    if missing:
        raise SinkError(f"{missing[0]}: no such recording")
    grpc_port = free_port(GRPC_PORT)
    web_port = free_port(WEB_PORT, [grpc_port])
    grpc = GrpcSinkConfig(mode="serve", url=f"rerun+http://{LOOPBACK}:{grpc_port}/proxy")
    procs: list[subprocess.Popen] = []
    try:
        procs.append(start_proxy(grpc))
        with contextlib.suppress(OSError):
            Path(f"/proc/{procs[0].pid}/autogroup").write_text("19")
        push([Path(p) for p in paths], grpc.url)
        procs.append(start_web_viewer(grpc.url, web_port))
        yield web_url(web_port, grpc.url), [web_port, grpc_port], [p.pid for p in procs]
    finally:
        for proc in reversed(procs):
            _stop_group(proc)


def run(paths: Sequence[Path], duration_s: float | None) -> int:
    """`forksense view`: serve until Ctrl-C (or `duration_s`), printing where to look."""
    stop = {"now": False}

    def on_signal(*_: object) -> None:
        stop["now"] = True

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    try:
        with serve(paths) as (url, ports, _):
            forwards = " ".join(f"-L {p}:{LOOPBACK}:{p}" for p in ports)
            print(f"forksense view: viewer: open {url}", flush=True)
            there = f"ssh -N {forwards} USER@TRUCK, then open the same URL there"
            print(f"forksense view: viewer: from another machine: {there}", flush=True)
            end = time.monotonic() + duration_s if duration_s else None
            while not stop["now"] and (end is None or time.monotonic() < end):
                time.sleep(0.2)
    except SinkError as exc:
        print(f"forksense view: {exc}", file=sys.stderr)
        return 2
    except (OSError, ValueError, RuntimeError) as exc:  # rerun's reader on a truncated or foreign file
        print(f"forksense view: {paths[0]}: cannot read: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    return 0
