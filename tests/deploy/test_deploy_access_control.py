"""Access control and mutual TLS of the three unit routers (deploy/zenoh/router_{sensor,gpu,safety}.json5),
run as real router processes on loopback with certificates from deploy/certs/make_certs.sh.

Each check pairs the denied put with an allowed one over the same path, so a broken link cannot pass for a
working rule: the allowed message must arrive first, then the denied one must still be missing.
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import pytest
import zenoh
from deploy_support import UNITS, Unit, client_config, make_certs

pytestmark = pytest.mark.integration

SAFETY_KEY = "fk/fk1/safety/command"


class Tap:
    """A subscriber that keeps (key, payload) of everything it gets."""

    def __init__(self, session: zenoh.Session, key_expr: str):
        self.got: list[tuple[str, bytes]] = []
        self.sub = session.declare_subscriber(
            key_expr, lambda s: self.got.append((str(s.key_expr), s.payload.to_bytes()))
        )

    def has(self, key: str, payload: bytes) -> bool:
        return (key, payload) in self.got


@contextlib.contextmanager
def sessions(*configs: zenoh.Config):
    opened: list[zenoh.Session] = []
    try:
        for c in configs:
            opened.append(zenoh.open(c))
        yield opened
    finally:
        for s in opened:
            s.close()


def deliver(
    allowed: list[tuple[zenoh.Session, str, bytes]],
    denied: list[tuple[zenoh.Session, str, bytes]],
    tap: Tap,
    timeout_s: float = 15.0,
) -> None:
    """Put both lists until every allowed message arrived, a few rounds more, then check none denied did."""
    deadline, extra_rounds = time.monotonic() + timeout_s, 5
    while extra_rounds:
        for session, key, payload in allowed + denied:
            session.put(key, payload)
        time.sleep(0.1)
        if all(tap.has(k, p) for _, k, p in allowed):
            extra_rounds -= 1
        elif time.monotonic() > deadline:
            pytest.fail(f"allowed messages never arrived (links down?): got {sorted(set(tap.got))}")
    leaked = [(k, p) for _, k, p in denied if tap.has(k, p)]
    assert not leaked, f"access control let through {leaked}"


def test_only_safety_unit_services_publish_safety_commands(routers: dict[str, Unit]) -> None:
    sensor, gpu, safety = routers["sensor"], routers["gpu"], routers["safety"]
    cfgs = [client_config(u.tcp) for u in (sensor, gpu, safety, safety)]
    with sessions(*cfgs) as (on_sensor, on_gpu, on_safety, listener):
        tap = Tap(listener, "fk/fk1/**")
        deliver(
            allowed=[(on_safety, SAFETY_KEY, b"safety"), (on_sensor, "fk/fk1/lidar/front/frame", b"sensor")],
            denied=[
                (on_sensor, SAFETY_KEY, b"sensor"),
                (on_gpu, SAFETY_KEY, b"gpu"),
                (on_sensor, "fk/fk1/can/0x101", b"sensor"),
                (on_gpu, "fk/fk1/can/0x101", b"gpu"),
            ],
            tap=tap,
        )


def test_safety_commands_reach_the_other_units(routers: dict[str, Unit]) -> None:
    """Egress and the other routers' ingress from the safety unit are open (the recorder sits on sensor)."""
    sensor, gpu, safety = routers["sensor"], routers["gpu"], routers["safety"]
    with sessions(*(client_config(u.tcp) for u in (safety, sensor, gpu))) as (on_safety, on_sensor, on_gpu):
        taps = [Tap(on_sensor, SAFETY_KEY), Tap(on_gpu, SAFETY_KEY)]
        deadline = time.monotonic() + 15
        while not all(t.has(SAFETY_KEY, b"stop") for t in taps):
            assert time.monotonic() < deadline, "safety command did not reach the sensor and gpu units"
            on_safety.put(SAFETY_KEY, b"stop")
            time.sleep(0.1)


def test_only_the_producing_unit_puts_frames_segmentations_and_health(routers: dict[str, Unit]) -> None:
    """Frames are the sensor unit's, segmentations the GPU unit's, each service's Health its own unit's:
    a process on another unit can neither forge an empty segmentation nor clear an upstream's health."""
    sensor, gpu, safety = routers["sensor"], routers["gpu"], routers["safety"]
    frame, seg = "fk/fk1/lidar/front/frame", "fk/fk1/perception/front/segmentation"
    health = "fk/fk1/health/{}"
    with sessions(*(client_config(u.tcp) for u in (sensor, gpu, safety, safety))) as (
        s_sen,
        s_gpu,
        s_saf,
        lis,
    ):
        tap = Tap(lis, "fk/fk1/**")
        deliver(
            allowed=[
                (s_sen, frame, b"sensor"),
                (s_gpu, seg, b"gpu"),
                (s_sen, health.format("ingest_front"), b"sensor"),
                (s_gpu, health.format("inference"), b"gpu"),
                (s_saf, health.format("safety"), b"safety"),
            ],
            denied=[
                (s_gpu, frame, b"gpu"),
                (s_saf, frame, b"safety"),
                (s_sen, seg, b"sensor"),
                (s_saf, seg, b"safety"),
                (s_sen, health.format("inference"), b"sensor"),
                (s_saf, health.format("inference"), b"safety"),
                (s_gpu, health.format("safety"), b"gpu"),
                (s_sen, health.format("safety"), b"sensor"),
                (s_gpu, health.format("preprocess_front"), b"gpu"),
                (s_saf, health.format("ingest_front"), b"safety"),
            ],
            tap=tap,
        )


def test_only_sensor_unit_publishes_scans(routers: dict[str, Unit]) -> None:
    sensor, gpu, safety = routers["sensor"], routers["gpu"], routers["safety"]
    scan = "fk/fk1/lidar/front/scan"
    with sessions(*(client_config(u.tcp) for u in (sensor, gpu, safety, gpu))) as (s_sen, s_gpu, s_saf, lis):
        tap = Tap(lis, "fk/fk1/lidar/**")
        deliver(
            allowed=[(s_sen, scan, b"sensor"), (s_saf, "fk/fk1/lidar/front/info", b"safety")],
            denied=[(s_gpu, scan, b"gpu"), (s_saf, scan, b"safety")],
            tap=tap,
        )


@pytest.mark.parametrize("router", UNITS)
def test_unit_certificate_is_the_identity_on_tls_links(
    routers: dict[str, Unit], certs: Path, router: str
) -> None:
    """Sessions on a router's TLS endpoint with another unit's certificate (as that unit's router comes in):
    only the safety unit's may publish safety commands and CAN frames, only the sensor unit's raw scans.
    On the safety router itself the
    publisher is its own service; its own certificate is no subject there (a router never dials itself)."""
    target = routers[router]
    others = [u for u in UNITS if u != router]
    configs = [client_config(target.tls, certs, u) for u in others] + [client_config(target.tcp)] * 2
    with sessions(*configs) as opened:
        *as_unit, own, listener = opened
        tap = Tap(listener, "fk/fk1/**")
        allowed, denied = [], []
        for name, session in zip(others, as_unit, strict=True):
            allowed.append((session, f"fk/fk1/probe/{name}", name.encode()))
            if name == "safety":
                allowed.append((session, SAFETY_KEY, b"safety"))
            else:
                denied += [(session, SAFETY_KEY, name.encode()), (session, "fk/fk1/can/0x101", name.encode())]
            scan = (session, "fk/fk1/lidar/front/scan", name.encode())
            (allowed if name == "sensor" else denied).append(scan)
        if router == "safety":
            allowed.append((own, SAFETY_KEY, b"own"))
        deliver(allowed=allowed, denied=denied, tap=tap)


def test_unknown_certificate_name_gets_nothing_through(routers: dict[str, Unit], certs: Path) -> None:
    """A certificate the vehicle CA signed for a name that is no unit matches no subject: default deny."""
    safety = routers["safety"]
    make_certs(certs, "intruder")  # the script reuses the CA it finds there
    with sessions(
        client_config(safety.tls, certs, "intruder"),
        client_config(safety.tls, certs, "sensor"),
        client_config(safety.tcp),
    ) as (intruder, as_sensor, listener):
        tap = Tap(listener, "fk/fk1/**")
        deliver(
            allowed=[(as_sensor, "fk/fk1/lidar/front/frame", b"sensor")],
            denied=[(intruder, "fk/fk1/lidar/front/frame", b"intruder"), (intruder, SAFETY_KEY, b"intruder")],
            tap=tap,
        )


@pytest.mark.slow  # each refused handshake waits out the client's 2 s connect timeout
def test_tls_endpoint_needs_a_certificate_from_the_vehicle_ca(
    routers: dict[str, Unit], certs: Path, tmp_path: Path
) -> None:
    tls = routers["sensor"].tls
    rogue = make_certs(tmp_path / "rogue", "sensor")  # same names, another CA
    no_client_cert = client_config(tls, certs, None)
    no_client_cert.insert_json5("transport/link/tls/enable_mtls", "false")
    refused = {
        "no client certificate": no_client_cert,
        "client does not know the CA": client_config(tls, certs, "gpu", ca=False),
        "certificate of another CA": mixed_config(tls, ca_dir=certs, key_dir=rogue, name="sensor"),
        "only another CA (self-made)": client_config(tls, rogue, "sensor"),
        "plain TCP on the TLS port": client_config(tls.replace("tls/localhost", "tcp/127.0.0.1")),
    }
    for why, config in refused.items():
        with pytest.raises(zenoh.ZError):
            session = zenoh.open(config)
            session.close()
            pytest.fail(f"session opened with {why}")
    with sessions(client_config(tls, certs, "gpu")) as (ok,):
        assert ok.info.routers_zid(), "the unit certificate should give a session on the router"


def mixed_config(endpoint: str, ca_dir: Path, key_dir: Path, name: str) -> zenoh.Config:
    config = client_config(endpoint, ca_dir, name)
    config.insert_json5("transport/link/tls/connect_private_key", f'"{key_dir / (name + ".key")}"')
    config.insert_json5("transport/link/tls/connect_certificate", f'"{key_dir / (name + ".pem")}"')
    return config
