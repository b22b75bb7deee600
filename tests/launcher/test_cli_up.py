"""`forksense up`, `top` and `echo` with real processes on 127.0.0.1.

A tiny graph (one router, the runtime test's source and relay peers) is run by `forksense up`; `echo`
and `top` read it; killing the relay shows the launcher restarting it. Bad graph files stop `up` with one
line before anything starts.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PEER = ROOT / "tests" / "common" / "runtime_peer.py"
FORKSENSE = [sys.executable, "-m", "services.cli"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _graph(tmp_path: Path, port: int, extra: str = "") -> Path:
    g = tmp_path / "graph.yaml"
    g.write_text(
        f"""name: tiny
vehicle: fkt
units:
  - name: local
    router: {{listen: ["tcp/127.0.0.1:{port}"]}}
services:
  - name: relay
    module: tests.common.runtime_peer_relay
    restart: {{policy: always, backoff_initial_ms: 100}}
{extra}"""
    )
    return g


def test_unknown_key_in_a_graph_stops_up_with_one_line(tmp_path):
    g = _graph(tmp_path, _free_port(), "    colour: blue\n")
    r = subprocess.run([*FORKSENSE, "up", str(g)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(g) in lines[0] and "colour" in lines[0] and "unknown key" in lines[0]


def test_missing_config_file_stops_up_before_anything_starts(tmp_path):
    g = _graph(tmp_path, _free_port(), "    config: deploy/config/nope.yaml\n")
    r = subprocess.run([*FORKSENSE, "up", str(g)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "nope.yaml" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def _wait_for(pattern: str, path: Path, timeout_s: float) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if path.is_file() and pattern in path.read_text():
            return True
        time.sleep(0.1)
    return False


@pytest.mark.integration
def test_up_runs_supervises_and_restarts_and_echo_and_top_see_it(tmp_path):
    port = _free_port()
    g = _graph(tmp_path, port)
    logs = tmp_path / "logs"
    up = subprocess.Popen(
        [*FORKSENSE, "up", str(g), "--logs", str(logs)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    source = None
    try:
        assert _wait_for("effective config", logs / "relay.log", 60), "relay did not start"
        source = subprocess.Popen(
            [
                sys.executable,
                str(PEER),
                "source",
                "--set",
                "vehicle=fkt",
                "--zenoh-connect",
                f"tcp/127.0.0.1:{port}",
            ],
            cwd=ROOT,
        )
        endpoint = ["--connect", f"tcp/127.0.0.1:{port}", "--vehicle", "fkt"]
        echo = subprocess.run(
            [*FORKSENSE, "echo", "fk/fkt/perception/front/segmentation", "-n", "2", *endpoint],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=ROOT,
        )
        assert echo.returncode == 0 and echo.stdout.count("(Segmentation)") == 2
        assert "bytes: DTYPE_UINT8" in echo.stdout and 'stage: "relay"' in echo.stdout
        top = subprocess.run(
            [*FORKSENSE, "top", "--once", "--wait", "3", *endpoint],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=ROOT,
        )
        assert top.returncode == 0 and "relay" in top.stdout
        # kill the relay: the launcher restarts it (a second "effective config" in its log)
        subprocess.run(["pkill", "-9", "-f", "tests.common.runtime_peer_relay"], check=False)
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end and (logs / "relay.log").read_text().count("effective config") < 2:
            time.sleep(0.2)
        assert (logs / "relay.log").read_text().count("effective config") >= 2, "relay was not restarted"
    finally:
        if source is not None:
            source.terminate()
            source.wait(10)
        os.killpg(up.pid, signal.SIGINT)
        out, _ = up.communicate(timeout=30)
    assert up.returncode == 0, out[-2000:]
    assert "relay exited with -9; restart in" in out
    assert "all processes stopped" in out
