"""Process supervision: start each service as its own OS process, restart by policy, stop cleanly.

Processes are spawned with subprocess (fork+exec of a fresh interpreter, never a fork of a Python that
holds a Zenoh session), each in its own session so that Ctrl-C reaches the launcher only, which then
stops them in reverse start order: SIGTERM, a grace period, SIGKILL. Every output line is prefixed with
the process name and also written to `<log_dir>/<name>.log`.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from forksense.paths import REPO_ROOT
from services.launcher.graph import RestartPolicy

RESET_BACKOFF_AFTER_S = 10.0  # a process that ran this long starts over with the initial backoff
CONFIG_ERROR_EXIT = 2  # run_service's exit code for a configuration error: restarting cannot help
# An error line of a service: its log's ERROR records, or the `forksense NAME: ...` line of a bad config
_ERROR_LINE = re.compile(r"^(?:\S+ \S+ E \[[^\]]*\] (?P<log>.*)|(?P<cli>forksense \S+: .*))$")


def lower_priority(pid: int, nice: int) -> None:
    """`nice` for the process's autogroup (its own session's scheduling group), where the kernel has
    them: each service leads its own session, so only the autogroup's nice weighs against the other
    services (a thread's own nice only counts inside its group). Refused: left as is."""
    if nice > 0:
        with contextlib.suppress(OSError):
            Path(f"/proc/{pid}/autogroup").write_text(str(nice))


@dataclass
class ProcessSpec:
    name: str
    argv: list[str]  # after the interpreter, e.g. ["-m", "services.ingest.service", ...]
    restart: RestartPolicy = field(default_factory=RestartPolicy)
    stop_timeout_s: float = 5.0
    env: dict[str, str] = field(default_factory=dict)
    nice: int = 0  # > 0: the process and its autogroup yield the CPU to the others (graph.ServiceSpec)


@dataclass
class ProcessState:
    spec: ProcessSpec
    popen: subprocess.Popen | None = None
    started_at: float = 0.0
    restarts: int = 0
    backoff_s: float = 0.0
    next_start: float | None = None
    exit_codes: list[int] = field(default_factory=list)
    gave_up: bool = False
    held: bool = False  # stopped on purpose (Supervisor.hold): not restarted until released
    last_error: str = ""  # the last error line the process printed
    config_error: bool = False  # exited with CONFIG_ERROR_EXIT: not restarted, the launch failed

    @property
    def alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None


def next_backoff(policy: RestartPolicy, previous_s: float, ran_s: float) -> float:
    """Exponential backoff, reset after a long enough run."""
    initial, ceiling = policy.backoff_initial_ms / 1000, policy.backoff_max_ms / 1000
    if previous_s <= 0 or ran_s >= RESET_BACKOFF_AFTER_S:
        return initial
    return min(previous_s * 2, ceiling)


def should_restart(policy: RestartPolicy, exit_code: int, restarts: int, stopping: bool) -> bool:
    if stopping or restarts >= policy.max_restarts or exit_code == CONFIG_ERROR_EXIT:
        return False
    if policy.policy == "always":
        return True
    return policy.policy == "on-failure" and exit_code != 0


class Supervisor:
    def __init__(
        self, specs: list[ProcessSpec], log_dir: Path | None = None, echo: TextIO | None = sys.stdout
    ):
        self.states = [ProcessState(s) for s in specs]
        self.log_dir = log_dir
        self.echo = echo
        self.stopping = False
        self._lock = threading.Lock()
        if log_dir:
            log_dir.mkdir(parents=True, exist_ok=True)

    def state(self, name: str) -> ProcessState:
        return next(s for s in self.states if s.spec.name == name)

    def start(self) -> None:
        for st in self.states:
            self._spawn(st)

    def _spawn(self, st: ProcessState) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1", **st.spec.env}
        nice = ["nice", "-n", str(st.spec.nice)] if st.spec.nice else []  # every thread inherits it
        st.popen = subprocess.Popen(
            [*nice, sys.executable, *st.spec.argv],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
            cwd=REPO_ROOT,  # relative paths in configs (certificates, models) are repository-relative
            text=True,
            errors="replace",  # a stray non-UTF-8 byte must never kill the pump (the child would block)
            bufsize=1,
        )
        lower_priority(st.popen.pid, st.spec.nice)
        st.started_at, st.next_start = time.monotonic(), None
        threading.Thread(target=self._pump, args=(st, st.popen), daemon=True).start()

    def _pump(self, st: ProcessState, popen: subprocess.Popen) -> None:
        """Drain the child's output whatever happens to the log file or the terminal."""
        name = st.spec.name
        log = None
        if self.log_dir:
            with contextlib.suppress(OSError):
                log = open(self.log_dir / f"{name}.log", "a")  # noqa: SIM115
        try:
            for line in popen.stdout:  # type: ignore[union-attr]
                self._write(log, name, line)
                hit = _ERROR_LINE.match(line.rstrip())
                if hit:
                    st.last_error = hit.group("log") or hit.group("cli")
        finally:
            if log:
                with contextlib.suppress(OSError):
                    log.close()

    def _write(self, log: TextIO | None, name: str, line: str) -> None:
        with contextlib.suppress(OSError, ValueError):
            if log:
                log.write(line)
                log.flush()
            if self.echo:
                with self._lock:
                    self.echo.write(f"[{name}] {line}")
                    self.echo.flush()

    def poll(self) -> list[str]:
        """Reap exited processes and restart by policy; returns lines describing what happened."""
        events, now = [], time.monotonic()
        for st in self.states:
            if (
                st.popen is not None
                and st.popen.poll() is not None
                and st.next_start is None
                and not st.gave_up
                and not st.held
            ):
                code = st.popen.returncode
                st.exit_codes.append(code)
                if should_restart(st.spec.restart, code, st.restarts, self.stopping):
                    st.backoff_s = next_backoff(st.spec.restart, st.backoff_s, now - st.started_at)
                    st.next_start = now + st.backoff_s
                    events.append(f"{st.spec.name} exited with {code}; restart in {st.backoff_s:.1f} s")
                elif code == CONFIG_ERROR_EXIT and not self.stopping:
                    st.gave_up = st.config_error = True
                    time.sleep(0.05)  # the pump thread reads the last lines of the exited process
                    events.append(f"{st.spec.name}: configuration error, not restarted: {st.last_error}")
                else:
                    st.gave_up = True
                    events.append(f"{st.spec.name} exited with {code}; not restarted")
            elif st.next_start is not None and now >= st.next_start and not self.stopping:
                st.restarts += 1
                self._spawn(st)
                events.append(f"{st.spec.name} restarted (restart {st.restarts})")
        return events

    def stop(self) -> None:
        """SIGTERM to every live process, wait out the grace period, SIGKILL what is left."""
        self.stopping = True
        live = [st for st in reversed(self.states) if st.alive]
        for st in live:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(st.popen.pid, signal.SIGTERM)  # type: ignore[union-attr]
        deadline = time.monotonic() + max((st.spec.stop_timeout_s for st in live), default=0)
        for st in live:
            try:
                st.popen.wait(timeout=max(0.1, deadline - time.monotonic()))  # type: ignore[union-attr]
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(st.popen.pid, signal.SIGKILL)  # type: ignore[union-attr]
                st.popen.wait()  # type: ignore[union-attr]

    def config_errors(self) -> list[str]:
        """'NAME: error line' of each process that exited with a configuration error."""
        return [f"{st.spec.name}: {st.last_error or 'exit 2'}" for st in self.states if st.config_error]

    def hold(self, name: str) -> int | None:
        """Stop one process on purpose (SIGTERM, its grace period, SIGKILL) and keep it stopped: the
        restart policy does not apply until release(). Returns its exit code (None if it was not running).
        For benchmarks that compare the graph with and without a service in one run."""
        st = self.state(name)
        st.held, st.next_start = True, None
        if not st.alive:
            return None
        with contextlib.suppress(ProcessLookupError):
            os.killpg(st.popen.pid, signal.SIGTERM)  # type: ignore[union-attr]
        try:
            return st.popen.wait(timeout=st.spec.stop_timeout_s)  # type: ignore[union-attr]
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(st.popen.pid, signal.SIGKILL)  # type: ignore[union-attr]
            return st.popen.wait()  # type: ignore[union-attr]

    def release(self, name: str) -> None:
        """Start a held process again (a fresh start: not counted as a restart)."""
        st = self.state(name)
        if not st.held:
            raise ValueError(f"{name} is not held")
        st.held = False
        if not st.alive and not self.stopping:
            self._spawn(st)

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Fault injection: signal one process (the supervisor restarts it by its policy)."""
        st = self.state(name)
        if st.alive:
            os.killpg(st.popen.pid, sig)  # type: ignore[union-attr]
