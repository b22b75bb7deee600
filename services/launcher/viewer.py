"""Live debugging with rerun: the viewer that `forksense demo` and `forksense up` start beside the graph,
and (`forksense view`, for recordings, is the recorder's: services/recorder/view.py). Everything listens on
127.0.0.1 only.

--viewer web     a gRPC proxy (`rerun --serve-grpc --bind 127.0.0.1`) that the graph's recorder streams to
                 (grpc.mode connect) and rerun's web viewer served over HTTP (`rerun --serve-web --bind
                 127.0.0.1 ... URL`: the viewer's files only; the browser connects to the proxy itself).
--viewer native  the same proxy and rerun's native viewer connected to it, where a display exists.
--viewer none    neither (the recorder writes its files as configured).

The rerun processes are the launcher's own, started from rerun-sdk's binary (never its Python wrapper,
which leaves the binary running when it alone is signalled), each in a process group of its own at the
recorder's CPU priority (nice 19 by default; `priority.policy: normal` gives nice 0). They start before
the graph (the recorder finds its proxy listening) and stop after it (the recorder's last flush still
reaches the proxy): SIGTERM to the group, a grace period, SIGKILL. The proxy outlives a recorder
restart, so a viewer keeps its connection and what it has seen.

Only these forms idle: rerun 0.31.4 spins a core in `rerun --serve-web FILE.rrd` and `rerun
--serve-grpc FILE.rrd` (a thread polls LogReceiverSet::is_empty), viewer or not.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import quote

from forksense.config import ConfigError
from forksense.paths import rerun_cli
from services.launcher.supervisor import lower_priority

VIEWERS = ("web", "native", "none")
RECORDER_MODULE = "services.recorder.service"
GRPC_PORT, WEB_PORT = 9876, 9090  # rerun's own defaults, where free: the tunnel command stays short
START_TIMEOUT_S = 30.0  # a nice-19 process on a loaded box took over 10 s to bind its port
STOP_TIMEOUT_S = 3.0
LOOPBACK = "127.0.0.1"


def port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind((LOOPBACK, port))
        except OSError:
            return False
    return True


def pick_port(preferred: int, taken: frozenset[int] | set[int] = frozenset()) -> int:
    """`preferred` where nothing listens on it, else a free port the kernel picks."""
    if preferred not in taken and port_free(preferred):
        return preferred
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex((LOOPBACK, port)) == 0


def grpc_url(port: int) -> str:
    return f"rerun+http://{LOOPBACK}:{port}/proxy"


def web_url(web_port: int, sources: list[str]) -> str:
    """The web viewer's address with the data sources it opens (`?url=` once per source, encoded)."""
    query = "&".join(f"url={quote(s, safe='')}" for s in sources)
    return f"http://{LOOPBACK}:{web_port}/?{query}"


def tunnel_command(ports: list[int]) -> str:
    """The ssh line a laptop runs: the same ports on its own 127.0.0.1, so the same URL works there."""
    forwards = " ".join(f"-L {p}:{LOOPBACK}:{p}" for p in ports)
    return f"ssh -N {forwards} USER@TRUCK"


def has_display() -> bool:
    """An X11 or Wayland display this process can reach (what rerun's native viewer needs)."""
    wayland = os.environ.get("WAYLAND_DISPLAY")
    runtime = os.environ.get("XDG_RUNTIME_DIR", "")
    if wayland and (Path(wayland).is_absolute() or (Path(runtime) / wayland).exists()):
        return True
    display = os.environ.get("DISPLAY", "")
    if not display:
        return False
    if display.startswith(":"):  # a local server: its socket must be there
        number = display[1:].split(".")[0]
        return Path(f"/tmp/.X11-unix/X{number}").exists()
    return True  # a remote display (ssh -X): let the viewer try


def rerun_binary() -> str:
    found = rerun_cli()
    if found is None:
        raise ConfigError(
            "--viewer: rerun's executable not found (is rerun-sdk installed in this environment?)"
        )
    return str(found)


def start_group(argv: list[str], nice: int = 19) -> subprocess.Popen:
    """A rerun process in a session and process group of its own, at `nice` from its first instruction."""
    proc = subprocess.Popen(
        ["nice", "-n", str(nice), *argv],  # nice execs rerun: the same pid, every thread inherits it
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        errors="replace",
        start_new_session=True,
    )
    lower_priority(proc.pid, nice)
    return proc


def recorder_nice(graph: Any, name: str) -> int:
    """The CPU priority the recorder `name` runs at (its effective config: priority.policy normal is
    nice 0, else priority.nice), which its viewer processes share: they carry its data."""
    from forksense.config import load
    from services.launcher.graph import config_model, resolve

    spec = next(s for s in graph.services if s.name == name)
    model = config_model(spec.module)  # by module name, as the launcher validates every service's config
    cfg = load(model, resolve(spec.config), {"vehicle": graph.vehicle, **spec.set}) if model else None
    priority = getattr(cfg, "priority", None)
    return 0 if priority is None or priority.policy == "normal" else int(priority.nice)


def last_line(proc: subprocess.Popen) -> str:
    """The last line the process wrote to stderr (it has exited), for a one-line error."""
    err = (proc.stderr.read() if proc.stderr else "").strip().splitlines()
    return err[-1] if err else f"exit code {proc.returncode}"


def wait_listening(proc: subprocess.Popen, port: int, what: str, timeout_s: float = START_TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ConfigError(f"{what} exited at start: {last_line(proc)}")
        if listening(port):
            return
        time.sleep(0.05)
    raise ConfigError(f"{what} did not listen on {LOOPBACK}:{port} within {timeout_s:g} s")


def stop_group(proc: subprocess.Popen, timeout_s: float = STOP_TIMEOUT_S) -> None:
    """SIGTERM to the process's group, SIGKILL to what is left of it after `timeout_s`."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        pass
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)  # the group, whatever the first process left behind
    proc.wait()
    if proc.stderr:
        proc.stderr.close()


def recorder_names(graph: Any) -> list[str]:
    """The graph's recorder services (by module, whatever they are named)."""
    return [s.name for s in graph.services if s.module == RECORDER_MODULE]


@dataclass
class Viewer:
    """The live viewer of one run: plan it (ports, the recorder's overrides), start it, print where to
    look, stop it. `kind` "none" starts nothing."""

    kind: str = "none"
    grpc_port: int = 0
    web_port: int = 0
    nice: int = 19  # the recorder's (recorder_nice), set by start()
    procs: list[subprocess.Popen] = field(default_factory=list)

    @classmethod
    def plan(cls, kind: str) -> Viewer:
        if kind not in VIEWERS:
            raise ConfigError(f"--viewer {kind!r}: expected one of {', '.join(VIEWERS)}")
        if kind == "native" and not has_display():
            raise ConfigError(
                "--viewer native: no display here (DISPLAY / WAYLAND_DISPLAY unset or not reachable): use "
                "--viewer web and open the printed URL, or `rerun --connect` from a machine with a screen"
            )
        if kind == "none":
            return cls(kind)
        grpc_port = pick_port(GRPC_PORT)
        return cls(kind, grpc_port, pick_port(WEB_PORT, {grpc_port}) if kind == "web" else 0)

    @property
    def url(self) -> str:
        """What to open: the web viewer's address, or the gRPC address for `rerun --connect`."""
        return (
            web_url(self.web_port, [grpc_url(self.grpc_port)])
            if self.kind == "web"
            else grpc_url(self.grpc_port)
        )

    def overrides(self, graph: Any) -> dict[str, dict[str, Any]]:
        """--set overrides that point every recorder of `graph` at the proxy (none for --viewer none)."""
        if self.kind == "none":
            return {}
        names = recorder_names(graph)
        if not names:
            raise ConfigError(
                f"--viewer {self.kind}: the graph has no recorder ({RECORDER_MODULE}) to stream from"
            )
        return {n: {"grpc.mode": "connect", "grpc.url": grpc_url(self.grpc_port)} for n in names}

    def for_graph(self, graph: Any) -> Viewer:
        """Take the priority of `graph`'s recorder (its overrides applied) for the viewer's processes."""
        if self.kind != "none":
            self.nice = recorder_nice(graph, recorder_names(graph)[0])
        return self

    def __enter__(self) -> Viewer:
        if self.kind == "none":
            return self
        try:
            self._start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _start(self) -> None:
        rerun = rerun_binary()
        proxy = start_group(
            [rerun, "--serve-grpc", "--bind", LOOPBACK, "--port", str(self.grpc_port)], self.nice
        )
        self.procs.append(proxy)
        wait_listening(proxy, self.grpc_port, "rerun --serve-grpc")
        if self.kind == "web":
            web = [rerun, "--serve-web", "--bind", LOOPBACK, "--web-viewer-port", str(self.web_port)]
            self.procs.append(start_group([*web, grpc_url(self.grpc_port)], self.nice))
            wait_listening(self.procs[-1], self.web_port, "rerun --serve-web")
        else:
            self.procs.append(start_group([rerun, "--connect", grpc_url(self.grpc_port)], self.nice))
            check_started(self.procs[-1], "rerun native viewer")

    def stop(self) -> None:
        for proc in reversed(self.procs):
            stop_group(proc)
        self.procs.clear()

    def lines(self) -> list[str]:
        """What the command prints: where to look, here and from another machine."""
        if self.kind == "none":
            return []
        if self.kind == "native":
            return [f"viewer: rerun's native viewer, connected to {self.url}"]
        ports = [self.web_port, self.grpc_port]
        return [
            f"viewer: open {self.url}",
            f"viewer: from another machine: {tunnel_command(ports)}, then open the same URL there "
            "(a browser on this machine takes CPU from the pipeline)",
        ]


def check_started(proc: subprocess.Popen, what: str, settle_s: float = 2.0) -> None:
    """A viewer that exits at once (no usable display or GPU) is a one-line error, not a silent gap."""
    deadline = time.monotonic() + settle_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ConfigError(f"{what} exited at start: {last_line(proc)}")
        time.sleep(0.1)
