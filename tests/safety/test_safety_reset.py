"""The operator reset: OperatorReset frames -> one reset request per press (services/safety/reset.py),
into the policy (a manual person STOP released only at standstill), and `forksense can reset`, which
sends a press as the truck controller does (services/vehicle/reset.py), over a virtual and a Zenoh bus."""

from __future__ import annotations

import collections
import threading
import time

import can
import numpy as np
import pytest
from guard_scenes import FRONT_MOUNT, REAR_MOUNT, Scene, render, render_rear

from forksense.can import dbc, e2e
from forksense.can.dbc import Direction, Reason, ResetRequest, SafetyState
from forksense.contracts.classes import class_id
from node.can.log import FrameLog
from node.runtime import Service
from services.safety import policy
from services.safety.config import SafetyLimits, SensorCover
from services.safety.reset import ResetRequests
from services.safety.service import SafetySettings, VehicleStateReceiver, log_reset
from services.vehicle.reset import IDLE, PRESS, press_frames, send_press

CODEC = dbc.CanCodec(dbc.load_database())
MS = 1_000_000
T0 = 50_000 * MS
RESET, NONE = ResetRequest.RESET, ResetRequest.NONE


class Counts(collections.Counter):
    def __call__(self, name: str) -> None:
        self[name] += 1


def frame(request: ResetRequest, counter: int) -> bytes:
    return CODEC.encode_reset(dbc.ResetFrame(request, counter % e2e.COUNTER_MODULO))


def feed(rr: ResetRequests, requests: list[ResetRequest], t_ns: int, first_counter: int = 0) -> int:
    """Frames every 20 ms from t_ns, counters in sequence; returns the time of the last one."""
    for i, request in enumerate(requests):
        t_ns_i = t_ns + i * 20 * MS
        rr.receive(frame(request, first_counter + i), t_ns_i)
    return t_ns + (len(requests) - 1) * 20 * MS


def fresh() -> tuple[ResetRequests, Counts]:
    counts = Counts()
    return ResetRequests(CODEC, counts), counts


def test_a_single_frame_after_silence_never_resets():
    rr, counts = fresh()
    rr.receive(frame(RESET, 0), T0)
    assert not rr.take(T0 + MS)
    rr.receive(frame(NONE, 1), T0 + 300 * MS)  # after a silence beyond the 100 ms timeout: sync again
    rr.receive(frame(RESET, 2), T0 + 600 * MS)
    assert not rr.take(T0 + 601 * MS) and rr.presses == 0
    assert counts == {"operator_reset_rx_initial": 3}


def test_reset_frames_without_an_idle_frame_before_them_are_no_press():
    rr, _ = fresh()
    t = feed(rr, [RESET] * 10, T0)  # in sequence and accepted from the third on, but no NONE -> RESET edge
    assert not rr.take(t) and rr.presses == 0


def test_a_press_is_one_request_taken_by_one_decision():
    rr, counts = fresh()
    t = feed(rr, [NONE] * 3 + [RESET], T0)
    assert rr.take(t + MS)  # one decision sees it ...
    assert not rr.take(t + 21 * MS)  # ... and the next one does not
    t = feed(rr, [RESET] * 5, t + 20 * MS, first_counter=4)  # the same press goes on: nothing new
    assert not rr.take(t) and rr.presses == 1
    t = feed(rr, [NONE, RESET], t + 20 * MS, first_counter=9)  # a new press
    assert rr.take(t) and rr.presses == 2
    assert counts == {"operator_reset_rx_initial": 1, "operator_reset_rx_sync": 1, "operator_reset": 2}


def test_a_press_held_through_a_link_loss_or_stuck_on_is_not_pressed_again():
    rr, _ = fresh()
    t = feed(rr, [NONE] * 3 + [RESET] * 3, T0)
    assert rr.take(t)
    t = feed(rr, [RESET] * 10, t + 300 * MS, first_counter=6)  # 300 ms of silence, then RESET again
    assert not rr.take(t)
    t = feed(rr, [RESET] * 40, t + 20 * MS, first_counter=1)  # stuck at RESET
    assert not rr.take(t) and rr.presses == 1


def test_a_request_no_decision_took_in_time_is_dropped():
    rr, counts = fresh()
    t = feed(rr, [NONE] * 3 + [RESET], T0)
    assert not rr.take(t + 101 * MS)  # the decision loop stalled: no reset seconds later
    assert counts["operator_reset_expired"] == 1
    assert not rr.take(t + 102 * MS)


@pytest.mark.parametrize("raw", [1, 2, 4, 8, 11, 14, 15])
def test_stuck_or_flipped_request_bits_never_make_a_press(raw):
    rr, counts = fresh()

    def bad(counter: int) -> bytes:
        data = bytearray(8)
        data[1] = (raw << 4) | counter
        return e2e.protect(CODEC.data_id(CODEC.reset), bytes(data))

    for i in range(5):
        rr.receive(bad(i), T0 + i * 20 * MS)
    assert not rr.take(T0 + 100 * MS) and rr.presses == 0
    assert counts["operator_reset_rx_out_of_range"] == 3  # the first two are the sync phase's
    t = feed(rr, [NONE, NONE], T0 + 100 * MS, first_counter=5)
    rr.receive(bad(7), t + 20 * MS)  # between NONE and RESET: the button's state is unknown, no edge
    rr.receive(frame(RESET, 8), t + 40 * MS)
    assert not rr.take(t + 41 * MS) and rr.presses == 0
    t = feed(rr, [NONE, RESET], t + 60 * MS, first_counter=9)
    assert rr.take(t) and rr.presses == 1


def test_frames_of_another_message_or_length_are_refused():
    rr, counts = fresh()
    vehicle = CODEC.encode_vehicle(dbc.VehicleFrame(0.0, 0.0, Direction.STANDSTILL, 0))
    for i in range(4):  # a VehicleState payload on the reset id: another data id, so the CRC fails
        rr.receive(e2e.with_counter(vehicle, i), T0 + i * 20 * MS)
    rr.receive(frame(RESET, 0)[:4], T0 + 100 * MS)
    assert not rr.take(T0 + 101 * MS)
    assert counts == {"operator_reset_rx_wrong_crc": 4, "operator_reset_rx_bad_length": 1}


def test_the_safety_receiver_hands_reset_frames_to_their_own_e2e_receiver():
    svc = Service("safety", SafetySettings())  # not opened: counters only
    rx = VehicleStateReceiver(CODEC, svc, FrameLog(None))
    reset_id, vehicle_id = CODEC.reset.frame_id, CODEC.vehicle.frame_id
    for i, request in enumerate([NONE, NONE, NONE, RESET]):
        rx.on_message_received(
            can.Message(arbitration_id=reset_id, is_extended_id=False, data=frame(request, i))
        )
        data = CODEC.encode_vehicle(dbc.VehicleFrame(0.0, 0.0, Direction.STANDSTILL, i))
        rx.on_message_received(can.Message(arbitration_id=vehicle_id, is_extended_id=False, data=data))
    assert rx.latest is not None  # the interleaved reset frames did not break the vehicle state's sequence
    assert rx.resets.take(time.monotonic_ns())
    assert svc.counters == {
        "can_rx_initial": 1,
        "can_rx_sync": 1,
        "operator_reset_rx_initial": 1,
        "operator_reset_rx_sync": 1,
        "operator_reset": 1,
    }


# -- into the policy: manual person release -------------------------------------------------------

MANUAL = SafetyLimits(
    sensors={
        "front": SensorCover(sectors=["forward"], guard=FRONT_MOUNT),
        "rear_down": SensorCover(sectors=["reverse"], guard=REAR_MOUNT),
    },
    release={"person_release": "manual"},
)
PERSON_BOX = (3.9, 4.1, -0.2, 0.2, 0.0, 1.8)


def inputs(t: int, speed: float, person: bool, reset: bool) -> policy.Inputs:
    scene = Scene(boxes=[PERSON_BOX]) if person else Scene()
    frames = {}
    for name, fn, sc in (("front", render, scene), ("rear_down", render_rear, Scene())):
        xyz, valid = fn(sc, columns=512)
        frames[name] = policy.FrameInput(xyz, valid, t - 50 * MS, True)
    pts = [(4.0, 0.0, 1.0)] * 3 if person else [(30.0, 30.0, 0.0)]
    label = class_id("person") if person else class_id("driveable_ground")
    xyz = np.array(pts, np.float32)
    seg = policy.SensorInput(
        xyz, np.full(len(xyz), label, np.uint8), np.full(len(xyz), 0.99, np.float16), t - 50 * MS, True
    )
    direction = Direction.FORWARD if speed > 0 else Direction.STANDSTILL
    v = policy.VehicleInput(speed, 0.0, direction, t - 5 * MS, True)
    return policy.Inputs({"front": seg, "rear_down": seg}, v, reset_fault=reset, frames=frames)


class Loop:
    """The service loop's reset path: a press on CAN -> take() -> one decision."""

    def __init__(self) -> None:
        self.rr, _ = fresh()
        self.state, self.t, self.counter = policy.INITIAL_STATE, T0, 0

    def press(self) -> None:
        requests = [NONE] * 3 + [RESET] * 2 + [NONE]
        self.t = feed(self.rr, requests, self.t, first_counter=self.counter)
        self.counter += len(requests)

    def step(self, speed: float = 0.0, person: bool = False, ms: int = 20) -> policy.Decision:
        self.t += ms * MS
        d, self.state = policy.decide(
            inputs(self.t, speed, person, self.rr.take(self.t)), self.state, MANUAL, self.t
        )
        return d


def test_manual_person_stop_is_released_only_by_a_reset_at_standstill_never_while_moving():
    loop = Loop()
    d = loop.step(speed=0.4, person=True)
    assert d.state is SafetyState.STOP and d.reason & Reason.PERSON_STOP and loop.state.person_latched
    for _ in range(10):  # the person has gone, the truck rolls out: held
        d = loop.step(speed=0.3)
    assert d.state is SafetyState.STOP and d.reason & Reason.PERSON_STOP
    loop.press()  # pressed while moving: consumed and refused, not kept for later
    d = loop.step(speed=0.3)
    assert d.state is SafetyState.STOP and loop.state.person_latched
    for _ in range(60):  # at standstill, 1.2 s, beyond the hold: still latched without a new press
        d = loop.step()
    assert d.state is SafetyState.STOP and d.reason & Reason.PERSON_STOP and loop.state.person_latched
    loop.press()
    d = loop.step()
    assert d.state is SafetyState.STOP and d.reason & Reason.RELEASE_HOLD and not loop.state.person_latched
    d = loop.step(ms=MANUAL.release.hold_ms + 20)
    assert d.state is SafetyState.DRIVE


def test_a_reset_with_the_person_still_there_latches_again():
    loop = Loop()
    loop.step(person=True)
    loop.press()
    d = loop.step(person=True)
    assert d.state is SafetyState.STOP and d.reason & Reason.PERSON_STOP and loop.state.person_latched


def test_the_log_line_says_what_a_reset_did():
    stop = policy.PolicyState(SafetyState.STOP, Reason.OBSTACLE_STOP)
    latched = policy.PolicyState(SafetyState.STOP, Reason.PERSON_STOP, person_latched=True)
    fault = policy.PolicyState(SafetyState.FAULT, Reason.INTERNAL_ERROR)
    moving = policy.VehicleInput(0.4, 0.0, Direction.FORWARD, 0, True)
    assert "nothing latched" in log_reset(stop, stop, True, None)
    assert "refused" in log_reset(latched, latched, False, moving) and "0.40 m/s" in log_reset(
        latched, latched, False, moving
    )
    assert "no vehicle state" in log_reset(fault, fault, False, None)
    assert "latched again" in log_reset(latched, latched, True, moving)
    assert "FAULT released to STOP" in log_reset(fault, stop, True, moving)


# -- the sender: forksense can reset ----------------------------------------------------------------


def test_press_frames_are_idle_then_reset_then_none_in_sequence():
    frames = press_frames(CODEC, first_counter=13)
    decoded = [CODEC.decode_reset(f) for f in frames]
    assert [f.request for f in decoded] == [NONE] * IDLE + [RESET] * PRESS + [NONE]
    assert [f.counter for f in decoded] == [(13 + i) % 15 for i in range(len(frames))]
    rr, _ = fresh()
    for i, f in enumerate(frames):
        rr.receive(f, T0 + i * 20 * MS)
    assert rr.presses == 1


def test_send_press_sends_through_the_allowlist_at_the_cycle_time():
    tx_bus = can.Bus(interface="virtual", channel="fk_reset_press")
    rx_bus = can.Bus(interface="virtual", channel="fk_reset_press")
    waits: list[float] = []
    try:
        n = send_press(tx_bus, CODEC, FrameLog(None), sleep=waits.append)
        n += send_press(tx_bus, CODEC, FrameLog(None), sleep=waits.append)
        got = [rx_bus.recv(1.0) for _ in range(n)]
    finally:
        tx_bus.shutdown()
        rx_bus.shutdown()
    assert n == 2 * (IDLE + PRESS + 1) and all(m is not None for m in got)
    assert {(m.arbitration_id, m.is_extended_id, len(m.data)) for m in got} == {(0x201, False, 8)}
    # one wait after each frame, on a 20 ms schedule from the press's start (the sleep here returns at once)
    assert len(waits) == n and all(0.0 <= w <= 0.02 * (IDLE + PRESS + 1) for w in waits)
    rr, _ = fresh()
    for i, m in enumerate(got):  # as the safety stage receives them, 20 ms apart
        rr.receive(bytes(m.data), T0 + i * 20 * MS)
    assert rr.presses == 2  # a second run is a new press: its idle frames come before its RESET


def test_forksense_can_reset_sends_a_press_on_the_zenoh_bus(free_port):
    from services.cli import main

    listener = can.Bus(interface="zenoh", channel="vcan0", listen=[f"tcp/127.0.0.1:{free_port}"], connect=[])
    got: list[can.Message] = []
    stop = threading.Event()

    def collect() -> None:
        while not stop.is_set():
            msg = listener.recv(0.05)
            if msg is not None:
                got.append(msg)

    thread = threading.Thread(target=collect, daemon=True)
    thread.start()
    try:
        assert main(["can", "reset", "--connect", f"tcp/127.0.0.1:{free_port}"]) == 0
        deadline = time.monotonic() + 3
        while len(got) < IDLE + PRESS + 1 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        stop.set()
        thread.join(2)
        listener.shutdown()
    assert {m.arbitration_id for m in got} == {CODEC.reset.frame_id}
    rr, _ = fresh()
    for i, m in enumerate(got):  # the frames as sent; the bus's own timing is not what this checks
        rr.receive(bytes(m.data), T0 + i * 20 * MS)
    assert rr.presses == 1


def test_forksense_can_reset_without_a_bus_is_one_line(capsys):
    from services.cli import main

    assert main(["can", "reset", "--interface", "socketcan", "--channel", "fk_no_such_can"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("forksense can reset: cannot open the socketcan bus") and err.count("\n") == 1
