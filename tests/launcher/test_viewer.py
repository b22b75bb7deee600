"""The live viewer (services/launcher/viewer.py) and `--viewer` / `--set` of `forksense up` and `demo`.

Pure parts (URLs, the tunnel line, the plan, the recorder's overrides, SERVICE:KEY=VALUE) without
processes; then the real rerun processes: only on 127.0.0.1, answering, and none left once stopped, also
after `forksense up --viewer web` and `forksense demo --viewer web` have ended.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import psutil
import pytest
from helpers import endpoint, wait_for

from forksense.config import ConfigError
from forksense.paths import REPO_ROOT
from services.launcher import viewer as v
from services.launcher.graph import load_graph, service_sets

FORKSENSE = [sys.executable, "-m", "services.cli"]
DEMO_GRAPH = REPO_ROOT / "deploy/graphs/demo.yaml"


def test_web_url_encodes_each_source_as_its_own_url_parameter():
    url = v.web_url(9090, [v.grpc_url(9876)])
    assert url == "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"
    two = v.web_url(1, ["http://127.0.0.1:2/0/a.rrd", "http://127.0.0.1:2/1/b.rrd"])
    assert two.count("url=") == 2 and "%2F1%2Fb.rrd" in two


def test_tunnel_command_forwards_the_same_ports_to_loopback():
    assert v.tunnel_command([9090, 9876]) == "ssh -N -L 9090:127.0.0.1:9090 -L 9876:127.0.0.1:9876 USER@TRUCK"


def test_an_unknown_viewer_kind_is_one_line():
    with pytest.raises(ConfigError, match="expected one of web, native, none"):
        v.Viewer.plan("vr")


def test_native_without_a_display_is_one_line(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ConfigError) as exc:
        v.Viewer.plan("native")
    assert "no display" in str(exc.value) and "\n" not in str(exc.value)


def test_a_display_whose_socket_is_absent_is_no_display(monkeypatch):
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setenv("DISPLAY", ":4242")
    assert not v.has_display()
    monkeypatch.setenv("DISPLAY", "remote-host:10.0")  # ssh -X: the viewer may try
    assert v.has_display()


def test_pick_port_takes_the_preferred_port_only_when_it_is_free():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        assert v.pick_port(busy) != busy
    free = v.pick_port(0)
    assert v.pick_port(free) == free and v.pick_port(free, {free}) != free


def test_the_plan_points_every_recorder_at_the_proxy_and_none_changes_nothing():
    graph = load_graph(DEMO_GRAPH)
    plan = v.Viewer.plan("web")
    assert plan.overrides(graph) == {
        "recorder": {"grpc.mode": "connect", "grpc.url": f"rerun+http://127.0.0.1:{plan.grpc_port}/proxy"}
    }
    assert v.Viewer.plan("none").overrides(graph) == {} and v.Viewer.plan("none").lines() == []
    lines = plan.lines()
    assert lines[0] == f"viewer: open {plan.url}" and "ssh -N" in lines[1]


def test_a_viewer_for_a_graph_without_a_recorder_is_one_line():
    graph = load_graph(DEMO_GRAPH)
    graph.services = [s for s in graph.services if s.name != "recorder"]
    with pytest.raises(ConfigError, match="no recorder"):
        v.Viewer.plan("web").overrides(graph)


def test_service_sets_reads_service_key_value_items():
    graph = load_graph(DEMO_GRAPH)
    items = ["recorder:grpc.mode=serve", "recorder:decimation.points_every_nth=2", "safety:log_level=DEBUG"]
    assert service_sets(items, graph) == {
        "recorder": {"grpc.mode": "serve", "decimation.points_every_nth": 2},
        "safety": {"log_level": "DEBUG"},
    }


@pytest.mark.parametrize(
    ("item", "says"),
    [
        ("recorder", "expected SERVICE:KEY=VALUE"),
        ("nobody:a=1", "no service 'nobody'"),
        ("recorder:x", "KEY=VALUE"),
    ],
)
def test_service_sets_rejects_a_bad_item_in_one_line(item, says):
    with pytest.raises(ConfigError) as exc:
        service_sets([item], load_graph(DEMO_GRAPH))
    assert says in str(exc.value) and "\n" not in str(exc.value)


def listeners(pids: list[int]) -> set[tuple[str, int]]:
    """(address, port) of every TCP socket the processes listen on."""
    found = set()
    for c in psutil.net_connections(kind="tcp"):
        if c.pid in pids and c.status == psutil.CONN_LISTEN:
            found.add((c.laddr.ip, c.laddr.port))
    return found


def get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, b""


def alive(pids: list[int]) -> list[int]:
    return [p for p in pids if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]


@pytest.mark.integration
def test_web_viewer_serves_on_loopback_only_and_leaves_nothing_behind():
    plan = v.Viewer.plan("web")
    with plan:
        pids = [p.pid for p in plan.procs]
        assert listeners(pids) == {("127.0.0.1", plan.grpc_port), ("127.0.0.1", plan.web_port)}
        status, body = get(plan.url)
        assert status == 200 and b"<html" in body.lower()
        assert all(psutil.Process(p).nice() == 19 for p in pids)  # the pipeline's CPU first
        assert all(psutil.Process(p).exe() == str(v.rerun_cli()) for p in pids)  # the binary, no wrapper
    assert alive(pids) == []


def rerun_pids(root_pid: int) -> list[int]:
    """rerun processes under `root_pid` now (the launcher's viewer and whatever a recorder started)."""
    try:
        kids = psutil.Process(root_pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []
    return [k.pid for k in kids if k.name() == "rerun"]


def run_watching(argv: list[str], url_timeout_s: float) -> tuple[int, str, list[int], set, tuple[int, bytes]]:
    """Run a forksense command; once it printed the viewer URL, note its rerun processes, their
    listening sockets and what the URL answers. Returns (exit code, output, rerun pids, listeners, reply)."""
    proc = subprocess.Popen(
        argv,
        cwd=REPO_ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    lines: list[str] = []
    url, pids, socks, reply = None, [], set(), (0, b"")
    deadline = time.monotonic() + url_timeout_s
    for line in proc.stdout:  # type: ignore[union-attr]
        lines.append(line)
        hit = re.search(r"viewer: open (\S+)", line)
        if hit and url is None:
            url = hit.group(1)
            pids = rerun_pids(proc.pid)
            socks, reply = listeners(pids), get(url)
        if url is None and time.monotonic() > deadline:
            break
    proc.wait(timeout=120)
    return proc.returncode, "".join(lines), pids, socks, reply


@pytest.mark.integration
@pytest.mark.slow
def test_up_with_a_web_viewer_streams_the_recorder_and_leaves_no_rerun_process(tmp_path, free_port):
    graph = tmp_path / "graph.yaml"
    graph.write_text(
        f"""name: viewer-test
vehicle: fkv
units:
  - name: local
    router: {{listen: ["{endpoint(free_port)}"]}}
services:
  - name: recorder
    module: services.recorder.service
    config: deploy/config/recorder.yaml
"""
    )
    rrd, logs = tmp_path / "rec" / "recording.rrd", tmp_path / "logs"
    argv = [*FORKSENSE, "up", str(graph), "--viewer", "web", "--logs", str(logs)]
    argv += ["--set", f"recorder:file.path={rrd}", "--set", "recorder:priority.policy=normal"]
    up = subprocess.Popen(
        argv,
        cwd=REPO_ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        first = up.stdout.readline()  # type: ignore[union-attr]
        url = re.search(r"viewer: open (\S+)", first)
        assert url, first
        pids = rerun_pids(up.pid)
        assert len(pids) == 2 and {ip for ip, _ in listeners(pids)} == {"127.0.0.1"}, (pids, listeners(pids))
        assert get(url.group(1))[0] == 200
        log = logs / "recorder.log"
        assert wait_for(lambda: log.is_file() and "recording [" in log.read_text(), 90, poll_s=0.2)
    finally:
        os.killpg(up.pid, signal.SIGINT)
        out, _ = up.communicate(timeout=60)
    assert up.returncode == 0, out[-3000:]
    log = (logs / "recorder.log").read_text()
    assert "to /" in log and "rerun+http://127.0.0.1:" in log  # a file and the viewer's proxy
    assert rrd.is_file() and rrd.stat().st_size > 0
    assert alive(pids) == []


@pytest.mark.integration
@pytest.mark.slow
def test_a_bad_set_or_no_display_stops_up_and_demo_before_anything_starts(tmp_path):
    env_free = {"DISPLAY": "", "WAYLAND_DISPLAY": ""}
    for cmd in (["up", str(DEMO_GRAPH)], ["demo", "--out", str(tmp_path)]):
        r = subprocess.run(
            [*FORKSENSE, *cmd, "--viewer", "native"],
            cwd=REPO_ROOT,
            capture_output=True,
            text=True,
            timeout=120,
            env={**os.environ, **env_free},
        )
        assert r.returncode == 2 and "no display" in r.stderr and len(r.stderr.strip().splitlines()) == 1
        r = subprocess.run(
            [*FORKSENSE, *cmd, "--set", "recorder:grpc.colour=blue"],
            cwd=REPO_ROOT,
            capture_output=True,
            text=True,
        )
        assert r.returncode == 2 and "grpc.colour: unknown key" in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


@pytest.mark.integration
@pytest.mark.slow
def test_demo_with_a_web_viewer_prints_the_url_and_leaves_no_rerun_process(tmp_path):
    from services.launcher.run import shipped_model

    if shipped_model() is None:
        pytest.skip("no shipped model (models/shipped/*.onnx)")
    argv = [*FORKSENSE, "demo", "--duration", "15", "--no-live", "--out", str(tmp_path), "--viewer", "web"]
    code, out, pids, socks, reply = run_watching(argv, url_timeout_s=60)
    assert "viewer: from another machine: ssh -N -L" in out
    assert len(pids) == 2 and {ip for ip, _ in socks} == {"127.0.0.1"} and reply[0] == 200, (pids, socks)
    assert code in (0, 1), out[-3000:]  # 1: a loaded box segmented nothing in 15 s; the viewer is judged
    assert alive(pids) == []


def test_rerun_cli_is_the_binary_not_the_python_wrapper():
    found = v.rerun_cli()
    assert found is not None and found.is_file()
    assert not found.read_bytes()[:2] == b"#!" and Path(sys.executable).parent != found.parent


def test_the_viewer_runs_at_its_recorders_priority():
    graph = load_graph(DEMO_GRAPH)
    assert v.Viewer.plan("web").for_graph(graph).nice == 19  # the shipped recorder.yaml: nice 19
    graph.services[-1].set["priority.policy"] = "normal"
    assert graph.services[-1].name == "recorder"
    assert v.Viewer.plan("web").for_graph(graph).nice == 0
