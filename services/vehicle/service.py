"""Vehicle simulator (`forksense vehicle-sim`): the truck controller on the other end of the CAN bus.

CAN in: SafetyCommand (every 20 ms) with E2E check (CRC, counter, 100 ms timeout from the DBC) and range
check. CAN out: VehicleState at 50 Hz. Zenoh out: `fk/{vehicle}/sim/vehicle/pose` (stream `sim_pose`,
VehicleState, 50 Hz) with the pose (x_m, y_m, yaw_rad), speed and steering, so the simulated sensors render
from it (closed loop); `vehicle/state` is the safety service's, read off CAN as on a real truck.
Drives the scenario's route (forksense/scenario.py) at v = min(v_plan, cap)
(services/vehicle/dynamics.py); with no valid SafetyCommand for the DBC's E2ETimeoutMs (100 ms; checked
every cycle, so it acts on 100 ms less one cycle) it brakes to a stop on its own and logs "safe state"
with the time since the last valid frame; its pose stream then carries crc_ok = false.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import can
from pydantic import Field, model_validator

from forksense.can import allowlist, dbc, e2e
from forksense.config import ServiceSettings
from forksense.contracts.messages import VehicleState
from forksense.scenario import RouteSpec, load_scenario
from node.can.interface import CanBusSettings, GuardedSender, open_bus
from node.can.log import FrameLog
from node.runtime import Service, derive_header, now_ns, realtime, run_service
from services.vehicle import dynamics as D
from services.vehicle.counters import COUNTERS

log = logging.getLogger("forksense")


class VehicleSimSettings(ServiceSettings):
    can: CanBusSettings = CanBusSettings()
    scenario: Path | None = None  # its route wins over `route`
    route: RouteSpec | None = None
    rate_hz: float = Field(50.0, gt=0, le=200)
    wheelbase_m: float = Field(1.6, gt=0)
    accel_mps2: float = Field(0.5, gt=0)
    decel_mps2: float = Field(1.0, gt=0)  # loaded truck
    max_steer_rad: float = Field(1.0, gt=0)
    # SCHED_FIFO priority of the 50 Hz control loop and the CAN receiver where the OS allows it, below
    # the safety stage's sender (30): a controller that misses frames goes to its safe state; 0: never ask
    realtime_priority: int = Field(25, ge=0, le=99)

    @model_validator(mode="after")
    def _has_route(self) -> VehicleSimSettings:
        if self.scenario is None and self.route is None:
            raise ValueError("needs a scenario (with a route) or a route")
        return self

    def params(self) -> D.VehicleParams:
        return D.VehicleParams(self.wheelbase_m, self.accel_mps2, self.decel_mps2, self.max_steer_rad)


class CommandReceiver(can.Listener):
    """Notifier thread: accepted SafetyCommand frames only; the rest counted."""

    def __init__(self, codec_: dbc.CanCodec, svc: Service, frame_log: FrameLog, cycle_ms: float) -> None:
        self.codec, self.svc, self.log = codec_, svc, frame_log
        msg = codec_.safety
        # the link is checked once per control cycle: one cycle less keeps the reaction within the DBC's bound
        timeout_ns = int((codec_.timeout_ms(msg) - cycle_ms) * 1_000_000)
        self.e2e = e2e.E2EReceiver(codec_.data_id(msg), msg.length, timeout_ns)
        self.allow = allowlist.receive_allowlist(codec_.db, dbc.VEHICLE_NODE)
        self.latest: dbc.SafetyFrame | None = None
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        self.log.on_message_received(msg)
        if not self.allow.allows(msg):
            self.svc.count("can_rx_unknown_id")
            return
        with self._lock:
            status = self.e2e.receive(bytes(msg.data), now_ns())
            if not status.accepted:
                self.svc.count(f"can_rx_{status.value}")
                return
            try:
                self.latest = self.codec.decode_safety(bytes(msg.data))
            except dbc.FrameError:
                # CRC and counter were right, so the link timer restarted: keeping the last good frame
                # would let a sender of garbage keep the truck at an old DRIVE cap. No usable frame: stop.
                self.latest = None
                self.svc.count("can_rx_out_of_range")

    def on_error(self, exc: Exception) -> None:
        """python-can's Notifier ends its thread on an exception no listener handles: a transient bus
        error (or a bug here) would end CAN reception for good while the process lives. Count, go on."""
        self.svc.count("can_rx_error")
        self.svc.ratelog.warning("can_rx_error", f"CAN receive error: {exc}")
        time.sleep(0.01)  # a bus that keeps failing must not spin this thread

    def link(self, t_ns: int) -> tuple[bool, dbc.SafetyFrame | None, float]:
        """(link ok, latest frame, ms since the last accepted frame)."""
        with self._lock:
            last = self.e2e.last_ok_ns
            since_ms = (t_ns - last) / 1e6 if last is not None else float("inf")
            return not self.e2e.timed_out(t_ns), self.latest, since_ms


def resolve_route(cfg: VehicleSimSettings) -> RouteSpec:
    if cfg.scenario is not None:
        scenario = load_scenario(cfg.scenario)
        if scenario.route is not None:
            return scenario.route
    if cfg.route is None:
        raise ValueError(f"{cfg.scenario}: the scenario has no route and the config gives none")
    return cfg.route


def body(svc: Service, cfg: VehicleSimSettings) -> None:
    log.info("control loop and CAN receiver: %s", realtime(cfg.realtime_priority))
    route = resolve_route(cfg)
    db = dbc.load_database()
    codec_ = dbc.CanCodec(db)
    frame_log = FrameLog(cfg.can.log_path)
    bus = open_bus(
        cfg.can, allowlist.receive_allowlist(db, dbc.VEHICLE_NODE), session=svc.session, vehicle=svc.vehicle
    )
    receiver = CommandReceiver(codec_, svc, frame_log, 1000.0 / cfg.rate_hz)
    notifier = can.Notifier(bus, [receiver])
    sender = GuardedSender(bus, allowlist.send_allowlist(db, dbc.VEHICLE_NODE), frame_log)
    for fn in (bus.shutdown, frame_log.stop, notifier.stop):
        svc.on_close(fn)
    poses = svc.publisher("sim_pose")
    params, dt = cfg.params(), 1.0 / cfg.rate_hz
    sim, counter, safe = D.start_state(route), 0, None
    next_t = time.monotonic()
    while svc.running:
        t = now_ns()
        link_ok, frame, since_ms = receiver.link(t)
        if safe is not (not link_ok):
            safe = not link_ok
            log.info(
                "%s (%.1f ms since the last valid SafetyCommand)",
                "safe state" if safe else "link ok",
                since_ms,
            )
            svc.count("safe_state_entered" if safe else "link_restored")
        steer, v_plan = D.pursue(route, sim, params)
        sim = D.step(sim, D.target_speed(frame, link_ok, v_plan), steer, params, dt)
        counter = e2e.next_counter(counter)
        direction = dbc.Direction.FORWARD if sim.speed_mps > 1e-3 else dbc.Direction.STANDSTILL
        vf = dbc.VehicleFrame(min(sim.speed_mps, 5.0), sim.steer_rad, direction, counter)
        data = codec_.encode_vehicle(vf)
        sender.send(
            can.Message(arbitration_id=codec_.vehicle.frame_id, is_extended_id=False, data=data), time.time()
        )
        poses.put(
            VehicleState(
                header=derive_header(None, "yard", stamp_ns=t),
                speed_mps=sim.speed_mps,
                steering_angle_rad=sim.steer_rad,
                direction=int(direction),
                alive_counter=counter,
                crc_ok=link_ok,
                x_m=sim.x_m,
                y_m=sim.y_m,
                yaw_rad=sim.yaw_rad,
            )
        )
        svc.status = f"{'SAFE STATE' if safe else (frame.state.name if frame else '-')} v={sim.speed_mps:.2f}"
        next_t = max(next_t + dt, time.monotonic() - dt)
        svc.wait(max(0.0, next_t - time.monotonic()))


CONFIG_MODEL = VehicleSimSettings  # the launcher validates a graph's configs against it before starting


def main(argv: list[str] | None = None) -> int:
    return run_service("vehicle_sim", CONFIG_MODEL, body, argv, counters=COUNTERS)


if __name__ == "__main__":
    raise SystemExit(main())
