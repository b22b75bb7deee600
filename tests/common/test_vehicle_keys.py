"""Two vehicles on one Zenoh router share no key: every key (streams, health, the sensor metadata
queryable, CAN frames) is built from the key table with the vehicle id, so truck A's messages never reach
truck B's subscribers.

Real components on 127.0.0.1: a `python -m services.launcher.router` process (the `router` fixture), one
node-runtime Service per vehicle with its publishers and CAN bus over Zenoh, and a watcher session that
records every key put under `fk/**`.
"""

from __future__ import annotations

import threading
import time

import can
import pytest
from helpers import wait_for

from forksense.config import ServiceSettings, ZenohSettings
from forksense.contracts import topics
from forksense.contracts.messages import Frame, LidarScan, SafetyCommand, Segmentation
from node.can.interface import CanBusSettings, open_bus
from node.runtime import Service
from node.session import open_session

VEHICLES = ("truck_a", "truck_b")
MESSAGES = {"scan": LidarScan, "frame": Frame, "segmentation": Segmentation, "safety_command": SafetyCommand}


def kind_of(key: str) -> str:
    """Which table entry a concrete key belongs to: a stream's name, or 'can'."""
    hit = topics.match(key)
    if hit is not None:
        return hit[0].name
    return "can" if "/can/" in key else "?"


def client(router: str) -> ZenohSettings:
    """A client of the router (as services on a truck are): everything it sees went through the router."""
    return ZenohSettings(mode="client", connect=[router], shm_enabled=False)


class Watcher:
    """Every key put under fk/** on the router, as seen by a third session."""

    def __init__(self, router: str) -> None:
        self.keys: set[str] = set()
        self._lock = threading.Lock()
        self.session = open_session(client(router))
        self._sub = self.session.declare_subscriber("fk/**", self._on)

    def _on(self, sample) -> None:
        with self._lock:
            self.keys.add(str(sample.key_expr))

    def of(self, vehicle: str) -> set[str]:
        with self._lock:
            return {k for k in self.keys if k.startswith(f"fk/{vehicle}/")}

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


class Truck:
    """One vehicle's node: a Service publishing each stream once a cycle, an info queryable, a CAN bus."""

    def __init__(self, vehicle: str, router: str) -> None:
        settings = ServiceSettings(vehicle=vehicle, zenoh=client(router), health_period_ms=50)
        self.vehicle = vehicle
        self.svc = Service("keys", settings).open()
        self.pubs = {name: self.svc.publisher(name, sensor="front") for name in MESSAGES}
        self.scans = self.svc.subscriber("scan", sensor="front")
        info = topics.key("sensor_info", vehicle=vehicle, sensor="front")
        self.svc.queryable(info, lambda: vehicle.encode())
        self.tx = open_bus(CanBusSettings(interface="zenoh"), session=self.svc.session, vehicle=vehicle)
        self.rx = open_bus(CanBusSettings(interface="zenoh"), session=self.svc.session, vehicle=vehicle)

    def publish(self) -> None:
        for name, message in MESSAGES.items():
            self.pubs[name].put(message(sensor="front") if name != "safety_command" else message())
        self.tx.send(can.Message(arbitration_id=0x123, data=self.vehicle.encode()[:8], is_extended_id=False))

    def close(self) -> None:
        self.tx.shutdown()
        self.rx.shutdown()
        self.svc.close()


@pytest.mark.integration
def test_two_vehicles_on_one_router_share_no_key(router):
    watcher = Watcher(router)
    trucks = [Truck(v, router) for v in VEHICLES]
    try:
        every = {*MESSAGES, "health", "can"}

        def all_seen() -> bool:
            for t in trucks:
                t.publish()
            time.sleep(0.05)
            return all({kind_of(k) for k in watcher.of(t.vehicle)} >= every for t in trucks)

        assert wait_for(all_seen, timeout_s=20.0), {t.vehicle: sorted(watcher.of(t.vehicle)) for t in trucks}
        keys = {v: watcher.of(v) for v in VEHICLES}
        assert not keys["truck_a"] & keys["truck_b"]
        assert watcher.keys == keys["truck_a"] | keys["truck_b"], "every key carries its vehicle id"

        # what each truck receives is its own: scans, CAN frames, the metadata queryable
        a, b = trucks
        for truck in trucks:
            got = wait_for(lambda t=truck: (t.publish(), t.scans.recv(timeout_s=0.1))[1], timeout_s=10.0)
            assert got is not None and got.header.source == "keys"
            assert truck.scans.last_key.startswith(f"fk/{truck.vehicle}/")
            frames = [truck.rx.recv(0.2) for _ in range(3) if truck.publish() is None]
            assert any(frames) and all(
                f is None or bytes(f.data) == truck.vehicle.encode()[:8] for f in frames
            )
        for truck in trucks:
            replies = [
                r.ok.payload.to_bytes()
                for r in watcher.session.get(topics.key("sensor_info", vehicle=truck.vehicle, sensor="front"))
                if r.ok is not None
            ]
            assert replies == [truck.vehicle.encode()]
    finally:
        for t in trucks:
            t.close()
        watcher.close()


def test_every_key_template_starts_with_the_vehicle():
    """The table's promise, for every stream and every other key: fk/{vehicle}/..."""
    for entry in (*topics.STREAMS, *topics.KEYS):
        assert entry.key.startswith("fk/{vehicle}/"), entry.key
    assert topics.can_prefix("truck_a") == "fk/truck_a/can"
    assert topics.key("can", vehicle="truck_a", channel="vcan0") == "fk/truck_a/can/vcan0"
