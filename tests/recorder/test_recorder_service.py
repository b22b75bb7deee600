"""The recorder service as a real process on loopback: Segmentation + SafetyCommand in, an .rrd out.

This test process publishes (through a real Zenoh session); the recorder runs as its own process; the
.rrd is read back with rerun's reader and checked with the `rerun rrd` CLI.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import open_test_session, start_with_config, stop, zenoh_section
from test_recorder_dispatch import field_changes

from forksense.contracts.codec import decode
from forksense.contracts.messages import Health, SafetyCommand, Segmentation
from services.recorder import priority, sample, snapshot

RERUN = Path(sys.executable).with_name("rerun")


def start_recorder(tmp_path: Path, port: int, cli: bool = False, **extra) -> subprocess.Popen:
    cfg = {
        "zenoh": zenoh_section(listen=[port]),
        "health_period_ms": 200,
        "file": {"path": str(tmp_path / "out" / "recording.rrd"), "min_free_mb": 0},
        "decimation": {"every_nth": {"segmentation": 1, "safety_command": 1}, "points_every_nth": 2},
        # explicit keys (any key expression works) with rings deep enough that nothing is skipped here
        "keys": ["fk/fk1/perception/*/segmentation", "fk/fk1/safety/**", "fk/fk1/health/*"],
        "ring_depth": 64,
        **extra,
    }
    entry = ["services.cli", "recorder", "run"] if cli else ["services.recorder.service"]
    # a session of its own, as the launcher starts every service (and so its own scheduling autogroup)
    return start_with_config(entry, cfg, tmp_path / "recorder.yaml", start_new_session=True)


def wait_until_up(session, proc, timeout_s: float = 20.0) -> None:
    """The recorder's liveliness token, then its first Health (its body and subscribers are up)."""
    import zenoh

    health = session.declare_subscriber("fk/fk1/health/recorder", zenoh.handlers.RingChannel(1))
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        assert proc.poll() is None, proc.stderr.read()
        if health.try_recv() is not None:
            time.sleep(0.3)  # the body declares its subscribers right after the sinks open
            return
        time.sleep(0.05)
    raise AssertionError("recorder never published Health")


def thread_nice(pid: int) -> dict[int, tuple[str, int]]:
    """Thread id -> (name, nice value) of a process's threads (Linux /proc; field 19 of each stat)."""
    out: dict[int, tuple[str, int]] = {}
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            stat = (task / "stat").read_text()
        except OSError:  # the thread ended meanwhile
            continue
        name, fields = stat[stat.index("(") + 1 : stat.rindex(")")], stat[stat.rindex(")") + 2 :].split()
        out[int(task.name)] = (name, int(fields[16]))
    return out


@pytest.mark.integration
@pytest.mark.slow
def test_published_segmentations_and_commands_land_in_the_rrd(tmp_path, free_port):
    import zenoh

    port = free_port
    proc = start_recorder(tmp_path, port)
    session = open_test_session(connect=[port])
    sent = [
        (k, p)
        for k, p in sample.sequence(frames=6, rows=16, cols=128)
        if "segmentation" in k or "safety" in k
    ]
    try:
        wait_until_up(session, proc)
        nice = thread_nice(proc.pid) if sys.platform.startswith("linux") else {}
        group_nice = priority.autogroup_nice(proc.pid)
        health = session.declare_subscriber("fk/fk1/health/recorder", zenoh.handlers.RingChannel(1))
        pubs = {k: session.declare_publisher(k) for k in {k for k, _ in sent}}
        for key, payload in sent:
            pubs[key].put(payload)
            time.sleep(0.02)  # about the real rates; the ring channels keep only the latest
        session.put("fk/fk1/safety/command", b"\x0a\xff\xff\xff")  # undecodable, on a tapped key
        time.sleep(0.6)
        last = decode(Health, health.try_recv().payload.to_bytes())
        counters = last.counters
    finally:
        session.close()
        rc, _, err = stop(proc, 20)
    assert rc == 0, err
    # lowest CPU priority: its autogroup (what counts against the pipeline's processes) and its threads
    assert "main loop SCHED_OTHER, nice 19" in err
    if group_nice is not None:
        assert group_nice == 19 and "cpu priority: autogroup nice 19;" in err
    if nice:  # the main loop and rerun's threads at nice 19 (inherited); Zenoh's threads as they were
        rerun_threads = [n for name, n in nice.values() if name in ("file_writer", "ChunkBatcher::c")]
        assert nice[proc.pid][1] == 19 and rerun_threads and set(rerun_threads) == {19}, nice
        assert any(n == 0 for name, n in nice.values() if name.startswith("tokio-rt")), nice
    files = sorted((tmp_path / "out").glob("*.rrd"))
    assert [f.name for f in files] == ["recording.rrd"]
    ent = snapshot.read(files)
    sent_seg = [decode(Segmentation, p) for k, p in sent if k == "fk/fk1/perception/front/segmentation"]
    rows = snapshot.points(ent, "front")
    assert len(rows) == len(sent_seg) == 6
    assert [t for t, _, _ in rows] == [s.header.stamp_ns for s in sent_seg]
    assert len(rows[0][1]) == -(-sent_seg[0].point_labels.shape[0] // 2)
    commands = [decode(SafetyCommand, p) for k, p in sent if "safety" in k]
    assert len(ent["/vehicle/fields/stop"]) == field_changes(commands)  # drawn when they change
    assert len(ent["/plots/speed/speed_cap_mps"]) == len(commands)
    assert any(t.startswith("STOP") for r in ent["/safety/log"] for t in r.values["TextLog:text"])
    assert any("cannot decode SafetyCommand" in r.values["TextLog:text"][0] for r in ent["/recorder/log"])
    assert counters["malformed:safety_command"] == 1 and counters["logged:segmentation"] == 12
    inputs = {i.key: i for i in last.inputs}  # the runtime's taps report each key expression
    assert inputs["fk/fk1/perception/*/segmentation"].received == 12
    assert inputs["fk/fk1/safety/**"].errors == 1
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(files[0])], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr
    printed = subprocess.run([str(RERUN), "rrd", "print", str(files[0])], capture_output=True, text=True)
    assert "Blueprint" in printed.stdout  # the layout travels with the file


@pytest.mark.integration
def test_unwritable_recording_path_stops_at_start_with_one_line(tmp_path, free_port):
    """Through `forksense recorder run`, the way the launcher and a user start it."""
    blocker = tmp_path / "blocker"
    blocker.write_text("not a folder")
    proc = start_recorder(tmp_path, free_port, cli=True, file={"path": str(blocker / "recording.rrd")})
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 2
    lines = [line for line in err.splitlines() if "cannot write recordings" in line]
    assert len(lines) == 1 and str(blocker) in lines[0]
    assert "Traceback" not in err


def test_set_under_the_shipped_null_grpc_section_is_applied():
    """deploy/config/recorder.yaml has `grpc: null`; --set grpc.mode=serve fills in the section."""
    from forksense.config import load
    from forksense.paths import REPO_ROOT
    from services.recorder.config import RecorderConfig

    cfg = load(RecorderConfig, REPO_ROOT / "deploy/config/recorder.yaml", {"grpc.mode": "serve"})
    assert cfg.grpc is not None and cfg.grpc.mode == "serve" and cfg.grpc.port == 9876


@pytest.mark.parametrize(
    ("item", "says"), [("grpc.colour=blue", "grpc.colour: unknown key"), ("grpc.mode", "expected KEY=VALUE")]
)
def test_a_bad_set_on_the_command_line_is_one_line_and_exit_2(item, says):
    """Through `forksense recorder run`, before any Zenoh session or sink is opened."""
    from forksense.paths import REPO_ROOT

    cmd = [sys.executable, "-m", "services.cli", "recorder", "run"]
    cmd += ["--config", str(REPO_ROOT / "deploy/config/recorder.yaml"), "--set", item]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=REPO_ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and says in r.stderr, r.stderr
