"""`forksense up`, `top` and `echo` with real processes on 127.0.0.1.

A tiny graph (one router, the runtime test's source and relay peers) is run by `forksense up`; `echo`
and `top` read it; killing the relay shows the launcher restarting it. Bad graph files stop `up` with one
line before anything starts.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import endpoint, stop_all, wait_for

ROOT = Path(__file__).resolve().parents[2]
PEER = ROOT / "tests" / "common" / "runtime_peer.py"
FORKSENSE = [sys.executable, "-m", "services.cli"]


def _graph(tmp_path: Path, port: int, extra: str = "") -> Path:
    g = tmp_path / "graph.yaml"
    g.write_text(
        f"""name: tiny
vehicle: fkt
units:
  - name: local
    router: {{listen: ["{endpoint(port)}"]}}
services:
  - name: relay
    module: tests.common.runtime_peer_relay
    restart: {{policy: always, backoff_initial_ms: 100}}
{extra}"""
    )
    return g


def _forksense(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*FORKSENSE, *args], capture_output=True, text=True, timeout=60, cwd=ROOT)


def test_unknown_key_in_a_graph_stops_up_with_one_line(tmp_path, free_port):
    g = _graph(tmp_path, free_port, "    colour: blue\n")
    r = _forksense("up", str(g))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(g) in lines[0] and "colour" in lines[0] and "unknown key" in lines[0]


def test_missing_config_file_stops_up_before_anything_starts(tmp_path, free_port):
    g = _graph(tmp_path, free_port, "    config: deploy/config/nope.yaml\n")
    r = _forksense("up", str(g))
    assert r.returncode == 2 and "nope.yaml" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def _wait_for(pattern: str, path: Path, timeout_s: float):
    return wait_for(lambda: path.is_file() and pattern in path.read_text(), timeout_s, poll_s=0.1)


@pytest.mark.integration
def test_up_runs_supervises_and_restarts_and_echo_and_top_see_it(tmp_path, free_port):
    port = free_port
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
                endpoint(port),
            ],
            cwd=ROOT,
        )
        bus = ["--connect", endpoint(port), "--vehicle", "fkt"]
        echo = _forksense("echo", "fk/fkt/perception/front/segmentation", "-n", "2", *bus)
        assert echo.returncode == 0 and echo.stdout.count("(Segmentation)") == 2
        assert "bytes: DTYPE_UINT8" in echo.stdout and 'stage: "relay"' in echo.stdout
        top = _forksense("top", "--once", "--wait", "3", *bus)
        assert top.returncode == 0 and "relay" in top.stdout
        # kill the relay: the launcher restarts it (a second "effective config" in its log)
        import psutil

        relay = [
            c
            for c in psutil.Process(up.pid).children(recursive=True)
            if "tests.common.runtime_peer_relay" in " ".join(c.cmdline())
        ]
        assert len(relay) == 1
        relay[0].kill()  # this launcher's relay only, not anyone else's
        wait_for(lambda: (logs / "relay.log").read_text().count("effective config") >= 2, 30, poll_s=0.2)
        assert (logs / "relay.log").read_text().count("effective config") >= 2, "relay was not restarted"
    finally:
        if source is not None:
            stop_all([source])
        os.killpg(up.pid, signal.SIGINT)
        out, _ = up.communicate(timeout=30)
    assert up.returncode == 0, out[-2000:]
    assert "relay exited with -9; restart in" in out
    assert "all processes stopped" in out


def test_a_service_with_a_configuration_error_stops_up_with_its_line(tmp_path, free_port):
    extra = """  - name: bad
    module: tests.launcher.exit2_service
    restart: {policy: always, backoff_initial_ms: 100}
"""
    run = _forksense("up", str(_graph(tmp_path, free_port, extra)), "--duration", "40")
    assert run.returncode == 2, run.stderr[-2000:]
    assert (
        "forksense up: bad: configuration error, not restarted: bad: /nowhere/drive.osf: no such file"
        in run.stderr
    )
    assert "bad restarted" not in run.stderr


def test_top_and_echo_say_there_is_no_router(free_port):
    for args in (("top", "--once"), ("echo", "fk/fk1/safety/command")):
        run = _forksense(*args, "--connect", endpoint(free_port))
        assert run.returncode == 2
        assert run.stderr.strip() == f"forksense {args[0]}: no router at {endpoint(free_port)} " + (
            "(start the graph, or pass --connect ENDPOINT)"
        )
