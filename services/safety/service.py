"""Safety service: the latest segmentation per sensor + vehicle state from CAN -> decide() -> cyclic CAN.

Streams in: `fk/{vehicle}/perception/{sensor}/segmentation` (10 Hz, per configured sensor),
`fk/{vehicle}/health/*` (1 Hz, upstream services), VehicleState frames on CAN (50 Hz), OperatorReset
frames on CAN (while the operator holds the reset button: one reset request per press, reset.py). Out: the
SafetyCommand frame on CAN every 20 ms from python-can's cyclic sender, whose modifier fills in the
latest decision, the alive counter and the CRC, so frames keep going (STOP, or FAULT when the decision
loop stalls) whatever happens upstream; `fk/{vehicle}/safety/command` and `fk/{vehicle}/vehicle/state`
(50 Hz) on Zenoh. Starts in STOP (policy.INITIAL_STATE) and stays there until inputs are fresh.
A policy section that fails validation gives FAULT + CONFIG_ERROR frames instead of no frames.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import can
import numpy as np
from pydantic import Field

from forksense.can import allowlist, dbc, e2e
from forksense.config import ConfigError, ServiceSettings, validate
from forksense.contracts import codec, topics
from forksense.contracts.messages import Frame, Header, SafetyCommand, Segmentation, VehicleState
from node.can.interface import CanBusSettings, open_bus
from node.can.log import FrameLog
from node.runtime import Service, derive_header, lower_to, now_ns, realtime, run_service, stamp
from services.safety import guard, policy
from services.safety.config import SafetyLimits
from services.safety.counters import COUNTERS
from services.safety.reset import ResetRequests

log = logging.getLogger("forksense")
GUARD_BELOW_LOOP = 10  # the guard workers' real-time priority under the decision loop's


class _SafetyService(ServiceSettings):
    can: CanBusSettings = CanBusSettings()
    rate_hz: float = Field(50.0, gt=0, le=200)
    # the sender goes STOP (DEADLINE_MISS) if no decision for this long (finite: an infinite bound
    # repeats an old DRIVE)
    decision_stale_ms: float = Field(60.0, gt=0, allow_inf_nan=False)
    upstream_services: list[str] = Field(default_factory=lambda: ["inference"])
    publish_vehicle_state: bool = True  # the single producer of vehicle/state
    # SCHED_FIFO priority of the decision loop and the cyclic sender where the OS allows it (root, or
    # CAP_SYS_NICE / an rtprio limit: the systemd unit and compose.yaml grant it); 0: never ask
    realtime_priority: int = Field(30, ge=0, le=99)


class SafetySettings(_SafetyService):
    """The safety service's config, policy typed: what `forksense up` checks before any process starts
    (services/launcher/graph.py check_service_configs), so a broken policy stops it with one line."""

    policy: SafetyLimits = SafetyLimits()


class SafetyProcessSettings(_SafetyService):
    """What the running process loads: the same file with the policy still a mapping, validated in the
    body, so that a policy broken after the launcher's check (or a standalone run) gives FAULT +
    CONFIG_ERROR frames on CAN instead of no frames at all."""

    policy: dict[str, Any] = Field(default_factory=dict)


class Timeline:
    """The one clock of every hold, hysteresis and staleness decision: this process's monotonic clock.

    A capture stamp (the sensor's wall clock) is moved onto it once, at receipt: capture on the monotonic
    clock = monotonic now - (wall now - capture). A wall-clock step after receipt changes nothing; a step
    between capture and receipt shows once, as a message that is older (restrictive: stale) or from the
    future (restrictive: invalid beyond max_future_ms)."""

    def __init__(
        self, wall: Callable[[], int] = time.time_ns, mono: Callable[[], int] = time.monotonic_ns
    ) -> None:
        self.wall, self.mono = wall, mono

    def capture(self, stamp_wall_ns: int) -> int:
        return self.mono() - (self.wall() - stamp_wall_ns)

    def now(self) -> int:
        return self.mono()


def sensor_input(msg: Segmentation, timeline: Timeline) -> policy.SensorInput:
    """Raises codec.PayloadError on a malformed tensor."""
    pts = codec.from_tensor(msg.points_xyz_m)
    labels = codec.from_tensor(msg.point_labels)
    conf = codec.from_tensor(msg.point_confidence)
    return policy.SensorInput(pts, labels, conf, timeline.capture(msg.header.stamp_ns), msg.header.valid)


def frame_input(msg: Frame, timeline: Timeline) -> policy.FrameInput:
    """Raises codec.PayloadError on a malformed tensor."""
    valid = codec.from_tensor(msg.valid_mask, np.uint8, (None, None))
    xyz = codec.from_tensor(msg.xyz_m, np.float32, (3, *valid.shape))
    return policy.FrameInput(xyz, valid, timeline.capture(msg.header.stamp_ns), msg.header.valid)


class VehicleStateReceiver(can.Listener):
    """Notifier thread: VehicleState (E2E check, range-checked decode) and OperatorReset (handed to
    `resets`, its own E2E receiver); everything else is counted and dropped."""

    def __init__(self, codec_: dbc.CanCodec, svc: Service, frame_log: FrameLog) -> None:
        self.codec, self.svc, self.log = codec_, svc, frame_log
        msg = codec_.vehicle
        self.e2e = e2e.E2EReceiver(codec_.data_id(msg), msg.length, codec_.timeout_ms(msg) * 1_000_000)
        self.allow = allowlist.receive_allowlist(codec_.db, dbc.SAFETY_NODE)
        self.resets = ResetRequests(codec_, svc.count)
        self.latest: policy.VehicleInput | None = None
        self.last_frame: dbc.VehicleFrame | None = None

    def on_message_received(self, msg: can.Message) -> None:
        self.log.on_message_received(msg)
        if not self.allow.allows(msg):
            self.svc.count("can_rx_unknown_id")
            return
        t = time.monotonic_ns()  # receipt on the decisions' clock (Timeline); E2E timeouts too
        if msg.arbitration_id == self.resets.frame_id:
            self.resets.receive(bytes(msg.data), t)
            return
        status = self.e2e.receive(bytes(msg.data), t)
        if not status.accepted:
            self.svc.count(f"can_rx_{status.value}")
            return
        try:
            f = self.codec.decode_vehicle(bytes(msg.data))
        except dbc.FrameError:
            self.svc.count("can_rx_out_of_range")
            return
        # latest first: the decision loop reads last_frame, then latest.stamp_ns, from another thread
        self.latest = policy.VehicleInput(f.speed_mps, f.steering_angle_rad, f.direction, t, True)
        self.last_frame = f

    def on_error(self, exc: Exception) -> None:
        """python-can's Notifier ends its thread on an exception no listener handles: a transient bus
        error (or a bug here) would end CAN reception for good while the process lives. Count, go on."""
        self.svc.count("can_rx_error")
        self.svc.ratelog.warning("can_rx_error", f"CAN receive error: {exc}")
        time.sleep(0.01)  # a bus that keeps failing must not spin this thread


class CyclicCommand:
    """The modifier of python-can's cyclic task: latest decision -> counter -> CRC -> log."""

    def __init__(
        self,
        codec_: dbc.CanCodec,
        frame_log: FrameLog,
        stale_ms: float,
        send_allow: allowlist.Allowlist,
        count: Callable[..., None] | None = None,
    ) -> None:
        self.codec, self.log, self.stale_ns, self.allow = codec_, frame_log, stale_ms * 1e6, send_allow
        self.count = count or (lambda name: None)  # Service.count: health reports the tx errors
        self._decision = policy.Decision(policy.INITIAL_STATE.state, 0.0, policy.INITIAL_STATE.reason)
        self._decided_ns = time.monotonic_ns()  # monotonic: a wall-clock step must not hide a stall
        self._lock = threading.Lock()
        self.counter = 0
        self.sent = 0
        self.stale_sends = 0
        self.encode_errors = 0  # decisions no frame could carry: sent as FAULT instead
        self.send_errors = 0  # bus.send failures; the cyclic task keeps going (see on_error)

    def update(self, decision: policy.Decision) -> None:
        with self._lock:
            self._decision, self._decided_ns = decision, time.monotonic_ns()

    def frame(self) -> can.Message:
        return can.Message(arbitration_id=self.codec.safety.frame_id, is_extended_id=False, data=bytes(8))

    def __call__(self, msg: can.Message) -> None:
        with self._lock:
            d, age_ns = self._decision, time.monotonic_ns() - self._decided_ns
        if age_ns > self.stale_ns:  # the decision loop stalled: never repeat an old DRIVE
            d = policy.Decision(max(d.state, dbc.SafetyState.STOP), 0.0, d.reason | dbc.Reason.DEADLINE_MISS)
            self.stale_sends += 1
        self.counter = e2e.next_counter(self.counter)
        try:
            msg.data[:] = self.codec.encode_safety(self._frame(d))
        except Exception:  # noqa: BLE001 -- e.g. a class id the 4-bit signal cannot hold: send FAULT, not nothing
            self.encode_errors += 1
            self.count("can_tx_encode_error")
            fault = policy.Decision(dbc.SafetyState.FAULT, 0.0, dbc.Reason.INTERNAL_ERROR)
            msg.data[:] = self.codec.encode_safety(self._frame(fault))
        allowlist.check_send(self.allow, msg)
        self.sent += 1
        self.log.sent(msg, time.time())

    def _frame(self, d: policy.Decision) -> dbc.SafetyFrame:
        age = d.perception_age_ms if d.perception_age_ms != float("inf") else dbc.AGE_MAX_MS
        return dbc.SafetyFrame(
            d.state,
            d.speed_cap_mps,
            d.nearest_obstacle_m,
            d.nearest_obstacle_class,
            d.nearest_person_m,
            d.reason,
            age,
            self.counter,
        )

    def on_error(self, exc: Exception) -> bool:
        """python-can's cyclic task stops for good on an exception unless this says go on: a transient
        bus error (socketcan ENOBUFS) must not end the frames while the process lives."""
        self.send_errors += 1
        self.count("can_tx_send_error")
        if self.send_errors & (self.send_errors - 1) == 0:  # 1st, 2nd, 4th, ...: no 50 Hz log flood
            log.warning("safety command frame not sent (%d so far): %s", self.send_errors, exc)
        return True


def start_cyclic(bus: can.BusABC, sender: CyclicCommand) -> Any:
    """The 20 ms SafetyCommand task, with `on_error` set before its thread starts (send_periodic does not
    pass it through, and without it the first exception ends the frames for good)."""
    task: Any = bus.send_periodic(sender.frame(), 0.02, autostart=False, modifier_callback=sender)
    task.on_error = sender.on_error
    task.start()
    return task


def load_limits(cfg: SafetySettings | SafetyProcessSettings) -> SafetyLimits | None:
    if isinstance(cfg.policy, SafetyLimits):
        return cfg.policy
    try:
        return validate(SafetyLimits, cfg.policy, "policy")
    except ConfigError as exc:
        log.error("%s: sending FAULT (CONFIG_ERROR)", exc)
        return None


def command_header(perception: list[Header], decide_start_ns: int) -> Header:
    """The oldest perception input the decision used is the command's parent: its capture stamp and
    stage stamps make capture-to-CAN latency readable off every SafetyCommand."""
    parent = min(perception, key=lambda h: h.stamp_ns) if perception else None
    header = derive_header(parent, frame_id="vehicle", stamp_ns=None if parent else now_ns())
    header.valid = True  # the command itself is always a valid statement of what was sent
    stamp(header, "safety", decide_start_ns)
    return header


def command_message(
    d: policy.Decision, counter: int, vehicle: policy.VehicleInput | None, header: Header
) -> SafetyCommand:
    msg = SafetyCommand(
        header=header,
        state=int(d.state),
        speed_cap_mps=d.speed_cap_mps,
        reason_bits=int(d.reason),
        nearest_obstacle_m=-1.0 if d.nearest_obstacle_m is None else d.nearest_obstacle_m,
        nearest_obstacle_class=d.nearest_obstacle_class,
        nearest_person_m=-1.0 if d.nearest_person_m is None else d.nearest_person_m,
        perception_age_ms=min(d.perception_age_ms, 1e9),
        alive_counter=counter,
        stop_field_length_m=d.stop_field_length_m,
        slow_field_length_m=d.slow_field_length_m,
        field_width_m=d.field_width_m,
    )
    if vehicle is not None:
        msg.steering_angle_rad, msg.speed_mps = vehicle.steering_angle_rad, vehicle.speed_mps
    return msg


class Upstream:
    """Which upstream services are unhealthy: Health bound to its key (the service is the key's, never
    the payload's), and each one's liveliness token: absent (not yet declared, or lost when the process
    ends or its session drops) is unhealthy at once, without waiting for a Health message or a bound."""

    def __init__(self, services: list[str]) -> None:
        self.services = set(services)
        self._alive: set[str] = set()
        self._reported_bad: set[str] = set()
        self._lock = threading.Lock()

    @staticmethod
    def service_of(key: str) -> str | None:
        hit = topics.match(key)
        return hit[1].get("service") if hit and hit[0].name == "health" else None

    def on_token(self, key: str, alive: bool) -> None:
        name = self.service_of(key)
        if name in self.services:
            with self._lock:
                (self._alive.add if alive else self._alive.discard)(name)

    def on_health(self, key: str, ok: bool) -> None:
        name = self.service_of(key)
        if name in self.services:
            with self._lock:
                (self._reported_bad.discard if ok else self._reported_bad.add)(name)

    def unhealthy(self) -> frozenset[str]:
        with self._lock:
            return frozenset((self.services - self._alive) | self._reported_bad)


class FrameWorker(threading.Thread):
    """One thread per guarded sensor: its latest Frame -> FrameInput with the guard scan done
    (policy.prepare_frame), so the 50 Hz decision loop only reads the result. numba's kernels release
    the GIL: on two cores the scan runs beside the loop, not inside its 20 ms."""

    def __init__(
        self, svc: Service, name: str, limits: SafetyLimits, timeline: Timeline, priority: int = 0
    ) -> None:
        super().__init__(name=f"guard-{name}", daemon=True)
        self.svc, self.sensor, self.limits, self.timeline = svc, name, limits, timeline
        self.priority = priority  # below the loop's: the loop pre-empts a 10 ms scan
        self.sub = svc.subscriber("frame", depth=1, sensor=name)
        self.latest: policy.FrameInput | None = None
        self.header: Header | None = None

    def run(self) -> None:
        lower_to(self.priority)
        while self.svc.running:
            msg = self.sub.recv(timeout_s=0.2)
            if msg is None:
                continue
            msg = cast(Frame, msg)  # or a Split of one: the same attributes
            try:
                frame = frame_input(msg, self.timeline)
                policy.prepare_frame(frame, self.sensor, self.limits)
            except (codec.PayloadError, ValueError) as exc:
                self.svc.count(f"bad_frame:{self.sensor}")
                self.svc.ratelog.warning(f"frame:{self.sensor}", f"{self.sensor}: frame dropped: {exc}")
                continue
            self.latest, self.header = frame, msg.header


def body(svc: Service, cfg: SafetyProcessSettings) -> None:
    log.info("decision loop and cyclic sender: %s", realtime(cfg.realtime_priority))
    db = dbc.load_database()
    codec_ = dbc.CanCodec(db)
    frame_log = FrameLog(cfg.can.log_path)
    limits = load_limits(cfg)
    if limits is not None and any(c.guard for c in limits.sensors.values()):
        # before the cyclic sender and the loop exist: loading (or compiling) numba's kernels holds the
        # GIL for seconds, which inside the running loop would be missed deadlines at the first Frame
        t0 = time.monotonic()
        guard.warm_up()
        log.info("guard kernels ready in %.1f s", time.monotonic() - t0)
    bus = open_bus(
        cfg.can, allowlist.receive_allowlist(db, dbc.SAFETY_NODE), session=svc.session, vehicle=svc.vehicle
    )
    allow = allowlist.send_allowlist(db, dbc.SAFETY_NODE)
    sender = CyclicCommand(codec_, frame_log, cfg.decision_stale_ms, allow, svc.count)
    task = start_cyclic(bus, sender)
    receiver = VehicleStateReceiver(codec_, svc, frame_log)
    notifier = can.Notifier(bus, [receiver])
    svc.on_close(bus.shutdown)
    svc.on_close(frame_log.stop)
    svc.on_close(notifier.stop)
    svc.on_close(task.stop)
    timeline = Timeline()
    sensors = list(limits.sensors) if limits else []
    subs = {name: svc.subscriber("segmentation", sensor=name) for name in sensors}
    workers = {
        n: FrameWorker(svc, n, limits, timeline, cfg.realtime_priority - GUARD_BELOW_LOOP)
        for n in sensors
        if limits and limits.sensors[n].guard
    }
    for w in workers.values():
        w.start()
    upstream = Upstream(cfg.upstream_services)
    svc.watch_liveliness("health", upstream.on_token)
    io = LoopIO(svc.subscriber("health"), svc.publisher("safety_command"), None, timeline, upstream)
    if cfg.publish_vehicle_state:
        io.states = svc.publisher("vehicle_state")
    loop(svc, cfg, limits, subs, workers, io, receiver, sender)


@dataclass
class LoopIO:
    health: Any
    commands: Any
    states: Any
    timeline: Timeline
    upstream: Upstream


def _read_inputs(
    svc: Service,
    subs: dict[str, Any],
    io: LoopIO,
    latest: dict[str, policy.SensorInput],
    headers: dict[str, Header],
) -> None:
    for name, sub in subs.items():
        while (msg := sub.poll()) is not None:
            try:
                latest[name] = sensor_input(msg, io.timeline)
                headers[name] = msg.header
            except codec.PayloadError:
                svc.count(f"bad_segmentation:{name}")
    while (h := io.health.poll()) is not None:
        io.upstream.on_health(io.health.last_key, h.ok)


def loop(
    svc: Service,
    cfg: SafetyProcessSettings,
    limits: SafetyLimits | None,
    subs: dict[str, Any],
    workers: dict[str, FrameWorker],
    io: LoopIO,
    receiver: VehicleStateReceiver,
    sender: CyclicCommand,
) -> None:
    latest: dict[str, policy.SensorInput] = {}
    headers: dict[str, Header] = {}
    state = policy.INITIAL_STATE
    period_s = 1.0 / cfg.rate_hz
    deadline = Deadline(cfg.decision_stale_ms, svc)
    next_t = time.monotonic()
    while svc.running:
        _read_inputs(svc, subs, io, latest, headers)
        frames = {n: w.latest for n, w in workers.items() if w.latest is not None}
        used = {**headers, **{f"frame:{n}": w.header for n, w in workers.items() if w.header is not None}}
        now = io.timeline.now()
        reset = receiver.resets.take(now)
        inputs = policy.Inputs(dict(latest), receiver.latest, io.upstream.unhealthy(), reset, frames)
        with svc.stage("decide") as decide:
            if limits is None:
                decision, state_after = policy.fault_decision(dbc.Reason.CONFIG_ERROR)
            else:
                decision, state_after = policy.decide(inputs, state, limits, now)
        if reset:
            allowed = limits is not None and policy.reset_allowed(inputs, limits, now)
            log_reset(state, state_after, allowed, receiver.latest)
        state = state_after
        sender.update(decision)
        header = command_header(list(used.values()), decide.start_ns)
        io.commands.put(command_message(decision, sender.counter, receiver.latest, header))
        publish_vehicle_state(io.states, receiver)
        deadline.check(sender)
        svc.status = f"{decision.state.name} {_reason_names(int(decision.reason))}{deadline.status()}"
        next_t = max(next_t + period_s, time.monotonic() - period_s)  # no burst after a stall
        svc.wait(max(0.0, next_t - time.monotonic()))


def log_reset(
    before: policy.PolicyState, after: policy.PolicyState, allowed: bool, v: policy.VehicleInput | None
) -> str:
    """One line per operator reset press: what it released, or why it did nothing (returned for tests)."""
    was = "FAULT" if before.state is dbc.SafetyState.FAULT else "person STOP"
    if before.state is not dbc.SafetyState.FAULT and not before.person_latched:
        line = f"operator reset: nothing latched ({before.state.name})"
    elif not allowed:
        speed = "no vehicle state" if v is None else f"vehicle at {v.speed_mps:.2f} m/s"
        line = f"operator reset refused: needs a fresh, valid vehicle state at standstill ({speed})"
    elif after.state is dbc.SafetyState.FAULT or after.person_latched:
        line = f"operator reset: {was} latched again at once (the cause is still there)"
    else:
        line = f"operator reset: {was} released to {after.state.name} (the hold runs from here)"
    log.info("%s", line)
    return line


class Deadline:
    """Counts, logs and shows the cycles in which the cyclic sender had no fresh decision (it sent
    STOP + DEADLINE_MISS instead: CyclicCommand.stale_sends)."""

    def __init__(self, stale_ms: float, svc: Service) -> None:
        self.svc, self.stale_ms, self.seen = svc, stale_ms, 0

    def check(self, sender: CyclicCommand) -> None:
        missed = sender.stale_sends - self.seen
        if missed > 0:
            self.seen = sender.stale_sends
            self.svc.count("deadline_miss", missed)
            self.svc.ratelog.warning(
                "deadline_miss",
                f"decision loop missed its {self.stale_ms:g} ms deadline: {missed} STOP frame(s) sent "
                f"(DEADLINE_MISS), {self.seen} so far",
            )

    def status(self) -> str:
        return f" | deadline misses {self.seen}" if self.seen else ""


def publish_vehicle_state(states: Any, receiver: VehicleStateReceiver) -> None:
    if states is None or receiver.last_frame is None or receiver.latest is None:
        return
    f = receiver.last_frame
    states.put(
        VehicleState(
            header=derive_header(None, "vehicle", stamp_ns=now_ns()),
            speed_mps=f.speed_mps,
            steering_angle_rad=f.steering_angle_rad,
            direction=int(f.direction),
            alive_counter=f.counter,
            crc_ok=True,
        )
    )


def _reason_names(bits: int) -> str:
    """'NO_INPUT|SENSOR_UNCOVERED' of a reason bit field (readable in top and the logs); '' for none."""
    return "|".join(r.name or str(int(r)) for r in dbc.Reason if int(r) and bits & int(r))


CONFIG_MODEL = SafetySettings  # the launcher validates a graph's configs against it before starting


def main(argv: list[str] | None = None) -> int:
    return run_service("safety", SafetyProcessSettings, body, argv, counters=COUNTERS)


if __name__ == "__main__":
    raise SystemExit(main())
