"""`forksense demo` end to end: the real command, every process, a model; then its outputs are checked
against the output contracts of docs/design.md (summary.json keys and plausible values, a readable
rerun recording, a candump-format CAN log with the 50 Hz SafetyCommand)."""

from __future__ import annotations

import json
import subprocess
import sys

import can
import numpy as np
import pytest
import yaml
from conftest import REPO_ROOT

from forksense.can import dbc

pytestmark = [pytest.mark.integration, pytest.mark.slow]

DURATION_S = 40.0
SAFETY_PERIOD_MS = 20.0
STATES = {"DRIVE", "SLOW", "STOP", "FAULT"}
SUMMARY_KEYS = (
    "frames_in",
    "frames_segmented",
    "can_frames_sent",
    "latency_ms",
    "end_to_end_ms",
    "drops",
    "safety_events",
    "model",
    "vehicle",
    "reactions",
    "reaction",
    "deadline_misses",
    "can_period_ms",
)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory, demo_model):
    out = tmp_path_factory.mktemp("demo")
    argv = [sys.executable, "-m", "services.cli", "demo", "--duration", str(DURATION_S), "--no-live"]
    argv += ["--out", str(out), "--model", str(demo_model)]
    proc = subprocess.Popen(argv, cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        output, _ = proc.communicate(timeout=DURATION_S + 180)
    finally:
        if proc.poll() is None:
            proc.kill()  # the demo's own finally stops its children on SIGTERM; SIGKILL only on a hang
            proc.wait()
    return proc.returncode, output, out, demo_model


def _scan_rate_hz() -> float:
    graph = yaml.safe_load((REPO_ROOT / "deploy/graphs/demo.yaml").read_text())
    ingest = next(s for s in graph["services"] if s["name"] == "ingest_front")
    return 1000.0 / ingest["set"]["source.period_ms"]


def test_demo_exits_0_and_writes_a_plausible_summary(demo_run):
    code, output, out, model = demo_run
    assert code == 0, output[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert set(SUMMARY_KEYS) <= set(s), sorted(set(SUMMARY_KEYS) - set(s))
    assert s["model"] == model.name
    assert set(s["frames_in"]) == {"front", "rear_down"}
    max_scans = DURATION_S * _scan_rate_hz() * 1.2 + 5
    for sensor, n in s["frames_in"].items():
        assert 0.1 * max_scans < n <= max_scans, (sensor, n)
    assert 0 < s["frames_segmented"] <= sum(s["frames_in"].values())
    cycles = DURATION_S * 1000 / SAFETY_PERIOD_MS
    assert 0.5 * cycles < s["can_frames_sent"] <= 1.05 * cycles + 50, s["can_frames_sent"]
    for stage in ("ingest", "preprocess", "inference", "safety"):
        p = s["latency_ms"][stage]
        assert p["n"] > 0 and 0 <= p["p50"] <= p["p99"], (stage, p)
    e2e = s["end_to_end_ms"]
    # capture to CAN includes preprocessing: the geometric guard decides on each sensor's Frame (the
    # labels, seconds late on this CPU, can only add restriction and need not be in every command)
    assert e2e["p50"] >= s["latency_ms"]["preprocess"]["p50"], e2e
    assert all(isinstance(v, int) and v >= 0 for v in s["drops"].values()), s["drops"]
    events = s["safety_events"]
    assert events and events[0]["state"] == "STOP", events  # the safety stage starts in STOP
    assert all(e["state"] in STATES and isinstance(e["reason"], str) for e in events), events
    assert all(a["t_s"] <= b["t_s"] for a, b in zip(events, events[1:], strict=False))
    v = s["vehicle"]
    assert 0.0 <= v["max_speed_mps"] <= 1.0 + 1e-3 and v["distance_m"] >= 0.0, v  # the CPU profile's cap
    for r in s["reactions"]:  # persons pace across the lane: each crossing in reach is one entry
        assert r["t_s"] >= 0 and isinstance(r["cause"], str) and isinstance(r["stopped_before"], bool), r
        assert r["capture_to_stop_ms"] is None or r["capture_to_stop_ms"] >= 0, r
    assert s["reaction"]["intrusions"] == len(s["reactions"]), s["reaction"]
    assert isinstance(s["deadline_misses"], int)
    print(f"demo: frames_in {s['frames_in']} segmented {s['frames_segmented']} e2e {e2e} vehicle {v}")
    print(f"demo: reactions {s['reaction']}")


def test_raw_latency_samples_add_up(demo_run):
    """latency.json: one sample per command result; capture-to-CAN covers the stages it went through."""
    _, _, out, _ = demo_run
    raw = json.loads((out / "latency.json").read_text())
    e2e = np.asarray(raw["end_to_end_ms"])
    assert len(e2e) > 0
    stages = {k: np.asarray(v) for k, v in raw["stage_ms"].items()}
    # every command passed ingest, preprocess and safety (the guard's path); inference only where the
    # command used a segmentation
    guard_path = ("ingest", "preprocess", "safety")
    assert all(len(stages[k]) == len(e2e) for k in guard_path), {k: len(v) for k, v in stages.items()}
    assert len(stages.get("inference", ())) <= len(e2e)
    assert np.all(e2e + 1.0 >= sum(stages[k] for k in guard_path)), "a stage took longer than capture to CAN"


def test_recording_is_readable_by_rerun(demo_run):
    _, _, out, _ = demo_run
    rrd = out / "recording.rrd"
    assert rrd.stat().st_size > 0
    rerun = REPO_ROOT / ".venv/bin/rerun"
    if not rerun.is_file():
        pytest.skip(".venv/bin/rerun not found")
    res = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr


def test_can_log_is_candump_with_safety_commands_every_20_ms(demo_run):
    _, _, out, _ = demo_run
    frame_id = dbc.load_database().get_message_by_name("SafetyCommand").frame_id
    frames = list(can.CanutilsLogReader(str(out / "can.log")))  # python-can's candump -l reader
    stamps = np.asarray([f.timestamp for f in frames if f.arbitration_id == frame_id and not f.is_rx])
    assert len(stamps) > 100
    gaps_ms = np.diff(stamps) * 1000
    median, p99 = float(np.median(gaps_ms)), float(np.percentile(gaps_ms, 99))
    print(f"SafetyCommand period: median {median:.1f} ms, p99 {p99:.1f} ms, max {gaps_ms.max():.1f} ms")
    assert abs(median - SAFETY_PERIOD_MS) < 3, median
    assert p99 < 5 * SAFETY_PERIOD_MS, p99
