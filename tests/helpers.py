"""Helpers shared by the tests that run real processes on 127.0.0.1: ports, endpoints, waiting, Zenoh
sessions and service configs for a test, starting and ending processes.

Imported as `from helpers import ...` (tests/ is on sys.path through tests/conftest.py, as pytest's
rootdir-relative discovery puts it there); the fixtures built on these (`free_port`, `router`) live in
tests/conftest.py.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TypeVar

import yaml

REPO = Path(__file__).resolve().parents[1]
T = TypeVar("T")


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 the kernel hands out now (TCP by default, `socket.SOCK_DGRAM` for UDP)."""
    return free_ports(1, kind)[0]


def free_ports(n: int, kind: int = socket.SOCK_STREAM) -> list[int]:
    """`n` ports on 127.0.0.1, all sockets held until every port is chosen (so they differ)."""
    socks = [socket.socket(socket.AF_INET, kind) for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def port_open(port: int) -> bool:
    """Something accepts TCP connections on 127.0.0.1:port."""
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def wait_for(pred: Callable[[], T], timeout_s: float, poll_s: float = 0.02) -> T | None:
    """The first truthy value of `pred()` within `timeout_s` (polled every `poll_s`), else None."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(poll_s)
    return None


def zenoh_section(listen: Iterable[int] = (), connect: Iterable[int] = ()) -> dict:
    """The `zenoh:` section of a service config for a test: loopback endpoints, shared memory off."""
    return {
        "listen": [endpoint(p) for p in listen],
        "connect": [endpoint(p) for p in connect],
        "shm_enabled": False,
    }


def zenoh_settings(connect: Iterable[int] = (), listen: Iterable[int] = ()):
    """ZenohSettings for a test's session: loopback endpoints only (none: it delivers to itself), no shm."""
    from node.session import ZenohSettings

    return ZenohSettings(**zenoh_section(listen=listen, connect=connect))


def open_test_session(connect: Iterable[int] = (), listen: Iterable[int] = ()):
    """The test's own Zenoh session on loopback (shared memory off); the caller closes it."""
    from node.session import open_session

    return open_session(zenoh_settings(connect=connect, listen=listen))


def start_with_config(entry: list[str], cfg: dict, path: Path, **popen) -> subprocess.Popen:
    """`python -m <entry> --config <path>` after writing `cfg` to `path` as YAML (stderr piped, text)."""
    path.write_text(yaml.safe_dump(cfg))
    cmd = [sys.executable, "-m", *entry, "--config", str(path)]
    return subprocess.Popen(cmd, cwd=REPO, stderr=subprocess.PIPE, text=True, **popen)


def stop(proc: subprocess.Popen, timeout_s: float = 15.0) -> tuple[int, str | None, str | None]:
    """SIGTERM (if still running), then exit code, stdout and stderr; killed if it outlives `timeout_s`."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return proc.returncode, out, err


def stop_all(procs: Iterable[subprocess.Popen], sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> None:
    """Send `sig` to every running process, then reap each; one that outlives `timeout_s` is killed."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(sig)
    for p in procs:
        try:
            p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


def start_router(port: int, log: Path, timeout_s: float = 20.0) -> subprocess.Popen:
    """`python -m services.launcher.router --listen tcp/127.0.0.1:<port>`, its output in `log`; returns
    once it listens (fails with the log when it does not)."""
    argv = [sys.executable, "-m", "services.launcher.router", "--listen", endpoint(port)]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    with log.open("w") as out:
        proc = subprocess.Popen(argv, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT)
    if not wait_for(lambda: proc.poll() is not None or port_open(port), timeout_s) or proc.poll() is not None:
        stop_all([proc])
        raise AssertionError(f"router on {endpoint(port)} did not listen:\n{log.read_text()}")
    return proc


def collect(sub, message_type, count: int, deadline_s: float = 10.0) -> list:
    """Up to `count` messages decoded off a Zenoh FIFO subscriber within `deadline_s`."""
    from forksense.contracts.codec import decode

    out, end = [], time.monotonic() + deadline_s
    while len(out) < count and time.monotonic() < end:
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.01)
            continue
        out.append(decode(message_type, sample.payload.to_bytes()))
    return out


def drain(sub, message_type, wait_s: float) -> list:
    """Every message decoded off a Zenoh FIFO subscriber during the next `wait_s`."""
    return collect(sub, message_type, sys.maxsize, wait_s)


def latest_health(sub, timeout_s: float = 5.0):
    """The next Health off a (ring channel) subscriber within `timeout_s`, else AssertionError."""
    from forksense.contracts.codec import decode
    from forksense.contracts.messages import Health

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        sample = sub.try_recv()
        if sample is not None:
            return decode(Health, sample.payload.to_bytes())
        time.sleep(0.05)
    raise AssertionError("no Health received")
