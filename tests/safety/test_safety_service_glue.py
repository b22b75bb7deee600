"""services/safety/service.py glue: one monotonic timeline, Health bound to its key, liveliness."""

from __future__ import annotations

import numpy as np

from forksense.can.dbc import Direction, Reason, SafetyState
from forksense.contracts import codec
from forksense.contracts.classes import class_id
from forksense.contracts.messages import Frame, Header, Segmentation
from services.safety import policy
from services.safety.service import Timeline, Upstream, frame_input, sensor_input
from tests.safety.safety_table_limits import TABLE_LIMITS

S = 1_000_000_000
MS = 1_000_000


class Clocks:
    """A wall clock that an operator (or NTP) can step, and a monotonic one that only runs."""

    def __init__(self) -> None:
        self.wall_ns, self.mono_ns = 1_700_000_000 * S, 5_000 * S

    def run(self, ns: int) -> None:
        self.wall_ns += ns
        self.mono_ns += ns

    def timeline(self) -> Timeline:
        return Timeline(lambda: self.wall_ns, lambda: self.mono_ns)


def segmentation(stamp_wall_ns: int, points) -> Segmentation:
    pts = np.array(points, np.float32).reshape(-1, 3)
    msg = Segmentation(header=Header(stamp_ns=stamp_wall_ns, valid=True), sensor="front")
    msg.points_xyz_m.CopyFrom(codec.to_tensor(pts))
    msg.point_labels.CopyFrom(codec.to_tensor(np.full(len(pts), class_id("person"), np.uint8)))
    msg.point_confidence.CopyFrom(codec.to_tensor(np.full(len(pts), 0.9, np.float16)))
    return msg


def _run(clocks: Clocks, timeline: Timeline, step_ns: int):
    """A person STOP, then the person leaves; the wall clock steps by step_ns 40 ms into the clear time.
    Returns the decisions of the 300 ms after the step (hold 500 ms: all must still be STOP)."""
    person = [(3.2, 0.0, 1.0)]
    far = [(30.0, 30.0, 0.0)]
    state, out = policy.PolicyState(SafetyState.DRIVE, policy.NONE), []
    for k in range(40):
        points = person if k < 5 else far
        seg = sensor_input(segmentation(clocks.wall_ns - 60 * MS, points), timeline)
        vehicle = policy.VehicleInput(0.5, 0.0, Direction.FORWARD, timeline.now() - 5 * MS, True)
        inputs = policy.Inputs({"front": seg, "rear_down": seg}, vehicle)
        d, state = policy.decide(inputs, state, TABLE_LIMITS, timeline.now())
        if k == 7:
            clocks.wall_ns += step_ns
        if 7 <= k < 22:
            out.append(d)
        clocks.run(20 * MS)
    return out


def test_finding_3_clock_steps_never_shorten_a_hold():
    """The hold ran on the wall clock: a 1.5 s forward step released a person STOP after 40 ms."""
    for step in (1_500 * MS, -1_500 * MS, 60_000 * S, -60_000 * S):
        clocks = Clocks()
        decisions = _run(clocks, clocks.timeline(), step)
        assert all(d.state is SafetyState.STOP for d in decisions), (step, decisions[-1])


def test_capture_stamps_move_onto_the_monotonic_clock_at_receipt():
    clocks = Clocks()
    t = clocks.timeline()
    assert t.capture(clocks.wall_ns - 80 * MS) == clocks.mono_ns - 80 * MS
    stamp = t.capture(clocks.wall_ns - 80 * MS)
    clocks.wall_ns += 3600 * S  # a step after receipt changes nothing
    assert t.now() - stamp == 80 * MS
    # a step between capture and receipt shows once, restrictively: older (stale) or future (invalid)
    assert t.capture(clocks.wall_ns - 3600 * S - 80 * MS) == clocks.mono_ns - 3600 * S - 80 * MS


def test_frame_input_reads_the_geometry_and_moves_the_stamp():
    clocks = Clocks()
    valid = np.ones((4, 8), np.uint8)
    xyz = np.zeros((3, 4, 8), np.float32)
    msg = Frame(header=Header(stamp_ns=clocks.wall_ns - 30 * MS, valid=True), sensor="front")
    msg.valid_mask.CopyFrom(codec.to_tensor(valid))
    msg.xyz_m.CopyFrom(codec.to_tensor(xyz))
    f = frame_input(msg, clocks.timeline())
    assert f.xyz_m.shape == (3, 4, 8) and f.stamp_ns == clocks.mono_ns - 30 * MS and f.valid


def test_finding_4_health_is_bound_to_its_key_and_liveliness_counts_at_once():
    up = Upstream(["inference"])
    assert up.unhealthy() == {"inference"}  # no token yet: unhealthy
    up.on_token("fk/fk1/health/inference", True)
    assert up.unhealthy() == frozenset()
    # a Health saying ok for "inference" on another service's key is that service's, not inference's
    up.on_health("fk/fk1/health/ingest_front", True)
    up.on_health("fk/fk1/health/inference", False)
    assert up.unhealthy() == {"inference"}
    up.on_health("fk/fk1/health/ingest_front", True)  # cannot clear it
    assert up.unhealthy() == {"inference"}
    up.on_health("fk/fk1/health/inference", True)
    assert up.unhealthy() == frozenset()
    up.on_token("fk/fk1/health/inference", False)  # the process died: its token is gone
    assert up.unhealthy() == {"inference"}
    up.on_token("fk/fk1/not/a/health/key", True)
    assert Upstream.service_of("fk/fk1/perception/front/segmentation") is None


def test_unhealthy_upstream_is_restrictive():
    seg = policy.SensorInput(
        np.array([[30.0, 30.0, 0.0]], np.float32), np.array([5], np.uint8), np.ones(1, np.float16), 0, True
    )
    vehicle = policy.VehicleInput(0.5, 0.0, Direction.FORWARD, 0, True)
    inputs = policy.Inputs({"front": seg, "rear_down": seg}, vehicle, Upstream(["inference"]).unhealthy())
    d, _ = policy.decide(inputs, policy.PolicyState(SafetyState.DRIVE, policy.NONE), TABLE_LIMITS, 10 * MS)
    assert d.state is SafetyState.STOP and d.reason & Reason.UPSTREAM_UNHEALTHY


def test_realtime_is_asked_for_every_thread_and_refusal_is_reported():
    """Every thread of the process goes real-time (a normal-priority thread holding the GIL would stall
    the loop on a loaded box); a worker lowers itself; refusal is a line, not an error. Runs in a child
    process so that the test session's own threads keep their policy."""
    import subprocess
    import sys

    probe = """
import os, threading, time
from node.realtime import REALTIME, lower_to, ordinary, policy_of, realtime
assert realtime(0) == "real-time scheduling off"
stop = threading.Event()
early = threading.Thread(target=stop.wait); early.start()   # a thread that exists before the call
said = realtime(10)
print(said)
if said.startswith("SCHED_FIFO"):
    assert policy_of(early.native_id) == os.SCHED_FIFO, "an earlier thread kept its policy"
    seen = {}
    def worker():
        lower_to(5); seen["prio"] = os.sched_getparam(0).sched_priority; ordinary()
        seen["after"] = os.sched_getscheduler(0)
    t = threading.Thread(target=worker); t.start(); t.join()
    assert seen == {"prio": 5, "after": os.SCHED_OTHER}, seen
    print("threads real-time, worker lowered")
else:
    assert "not permitted" in said or said.startswith("already"), said
stop.set(); early.join()
"""
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith(("SCHED_FIFO", "already real-time")) or "not permitted" in out.stdout
