"""Real processes on 127.0.0.1: `forksense safety` and `forksense vehicle-sim` over ZenohBus.

The test feeds fresh segmentations with nothing in the fields for both sensors, watches the CAN bus,
the simulator's pose stream (its own link state in crc_ok) and vehicle/state (which only the safety
service publishes), then kills the safety process (SIGKILL) and measures how long the vehicle takes
to enter its own safe state.
Timings are printed; only states and their order are asserted.
"""

import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest
from guard_scenes import Scene, render, render_rear
from helpers import endpoint, free_ports, open_test_session, port_open, stop_all, wait_for

from forksense.can import dbc
from forksense.contracts import codec, topics
from forksense.contracts.messages import Frame, Header, Segmentation, VehicleState

pytestmark = [pytest.mark.integration, pytest.mark.slow]
REPO = Path(__file__).resolve().parents[2]
# what each sensor's Frame shows: the ground all around, nothing in the way (the geometric guard's input)
CLEAR_YARD = {"front": render(Scene()), "rear_down": render_rear(Scene())}


def start(args: list[str], log: Path) -> subprocess.Popen:
    out = log.open("w")
    return subprocess.Popen([sys.executable, "-m", "services.cli", *args], cwd=REPO, stdout=out, stderr=out)


def start_safety_and_vehicle(tmp_path: Path, *safety_set: str) -> tuple:
    """`forksense safety` (GPU profile, no upstream services; `safety_set`: more `--set` overrides) and
    `forksense vehicle-sim` as a peer mesh on loopback: safety listens, the vehicle listens and connects to
    it. Returns (safety_args, safety, vehicle, safety_port, vehicle_port) once both ports answer."""
    s_port, v_port = free_ports(2)
    safety_args = ["safety", "--config", "deploy/config/safety_gpu.yaml", "--zenoh-listen", endpoint(s_port)]
    safety_args += ["--set", "zenoh.connect=[]", "--set", "upstream_services=[]"]
    for override in safety_set:
        safety_args += ["--set", override]
    vehicle_args = ["vehicle-sim", "--config", "deploy/config/vehicle_sim.yaml", "--zenoh-listen"]
    vehicle_args += [endpoint(v_port), "--zenoh-connect", endpoint(s_port)]
    safety = start(safety_args, tmp_path / "safety.log")
    vehicle = start(vehicle_args, tmp_path / "vehicle.log")
    assert wait_for(lambda: all(port_open(p) for p in (s_port, v_port)), 30)
    return safety_args, safety, vehicle, s_port, v_port


class Observer:
    """The test's own Zenoh peer: publishes segmentations, records CAN frames, poses, vehicle states."""

    def __init__(self, ports: list[int]) -> None:
        self.session = open_test_session(connect=ports)
        self.codec = dbc.CanCodec(dbc.load_database())
        self.commands: list[tuple[float, dbc.SafetyState]] = []
        self.states: list[tuple[int, bool, float]] = []  # the simulator's pose stream
        self.reported: list[
            tuple[str, float]
        ] = []  # vehicle/state: (source, speed) as safety read it off CAN
        self.bus = can.Bus(interface="zenoh", channel="vcan0", session=self.session)
        self.notifier = can.Notifier(self.bus, [self._on_frame])
        self.subs = [
            self.session.declare_subscriber(topics.stream("sim_pose").format(vehicle="fk1"), self._on_pose),
            self.session.declare_subscriber(
                topics.stream("vehicle_state").format(vehicle="fk1"), self._on_state
            ),
        ]
        self.feeding = threading.Event()
        self._thread = threading.Thread(target=self._feed, daemon=True)
        self._thread.start()

    def _on_frame(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.codec.safety.frame_id:
            self.commands.append((msg.timestamp, self.codec.decode_safety(bytes(msg.data)).state))

    def _on_pose(self, sample) -> None:
        m = VehicleState.FromString(sample.payload.to_bytes())
        self.states.append((m.header.stamp_ns, m.crc_ok, m.speed_mps))

    def _on_state(self, sample) -> None:
        m = VehicleState.FromString(sample.payload.to_bytes())
        self.reported.append((m.header.source, m.speed_mps))

    def _feed(self) -> None:
        # nothing in the fields: one return of the ground far away (no point at all is a blind sensor)
        empty = (np.array([[30.0, 30.0, 0.0]], np.float32), np.array([5], np.uint8), np.ones(1, np.float16))
        while True:
            if self.feeding.is_set():
                for sensor in ("front", "rear_down"):
                    msg = Segmentation(header=Header(stamp_ns=time.time_ns(), valid=True), sensor=sensor)
                    msg.points_xyz_m.CopyFrom(codec.to_tensor(empty[0]))
                    msg.point_labels.CopyFrom(codec.to_tensor(empty[1]))
                    msg.point_confidence.CopyFrom(codec.to_tensor(empty[2]))
                    key = topics.stream("segmentation").format(vehicle="fk1", sensor=sensor)
                    self.session.put(key, msg.SerializeToString())
                    frame = Frame(header=Header(stamp_ns=time.time_ns(), valid=True), sensor=sensor)
                    frame.valid_mask.CopyFrom(codec.to_tensor(CLEAR_YARD[sensor][1]))
                    frame.xyz_m.CopyFrom(codec.to_tensor(CLEAR_YARD[sensor][0]))
                    key = topics.stream("frame").format(vehicle="fk1", sensor=sensor)
                    self.session.put(key, frame.SerializeToString())
            time.sleep(0.1)

    def close(self) -> None:
        self.feeding.clear()
        self.notifier.stop()
        for sub in self.subs:
            sub.undeclare()
        self.bus.shutdown()
        self.session.close()


def test_closed_loop_and_safe_state_when_safety_dies(tmp_path):
    # explicit peer mesh on loopback: safety listens; the vehicle listens and connects; the test joins both
    safety_args, safety, vehicle, s_port, v_port = start_safety_and_vehicle(tmp_path)
    obs = None
    try:
        obs = Observer([s_port, v_port])
        ok = wait_for(lambda: len(obs.commands) >= 25 and len(obs.states) > 0, 30)
        assert ok, (len(obs.commands), len(obs.states), (tmp_path / "vehicle.log").read_text()[-1500:])
        assert {s for _, s in obs.commands} == {dbc.SafetyState.STOP}  # STOP before the first input
        obs.feeding.set()
        assert wait_for(lambda: obs.states and obs.states[-1][2] > 0.2, 30)  # DRIVE: the truck moves
        assert obs.commands[-1][1] is dbc.SafetyState.DRIVE
        # vehicle/state comes from the safety service alone, with the speed it read off CAN
        assert wait_for(lambda: obs.reported and obs.reported[-1][1] > 0.2, 5)
        assert {src for src, _ in obs.reported} == {"safety"}
        ts = [t for t, _ in obs.commands[-60:]]
        periods = np.diff(ts) * 1e3
        print(
            f"SafetyCommand period over {len(periods)} frames: median {statistics.median(periods):.2f} ms, "
            f"p95 {np.percentile(periods, 95):.2f} ms, max {periods.max():.2f} ms (2-core CPU, not asserted)"
        )
        safety.send_signal(signal.SIGKILL)
        safety.wait(10)
        assert wait_for(lambda: not obs.states[-1][1], 10)  # the controller's own safe state
        last_cmd_ns = int(obs.commands[-1][0] * 1e9)
        safe_ns = next(t for t, ok, _ in obs.states if not ok and t > last_cmd_ns)
        print(f"vehicle safe state {(safe_ns - last_cmd_ns) / 1e6:.1f} ms after the last SafetyCommand frame")
        speed_at_safe = next(v for t, ok, v in obs.states if t >= safe_ns)
        assert wait_for(lambda: obs.states[-1][2] < speed_at_safe - 0.05, 5)  # braking
        assert 0 < safe_ns - last_cmd_ns < 2_000_000_000  # generous: the measured figure is printed above
        # a restarted safety process starts in STOP even though inputs are flowing
        n = len(obs.commands)
        safety = start(safety_args, tmp_path / "safety2.log")
        assert wait_for(lambda: len(obs.commands) > n + 5, 30)
        assert obs.commands[n][1] is dbc.SafetyState.STOP
    finally:
        if obs is not None:
            obs.close()
        stop_all((safety, vehicle), signal.SIGINT)
