"""The probe of deploy/check_compose.sh (services/launcher/deploy_probe.py) against the three unit routers
run from the shipped configs: `watch` counts and decodes the safety unit's commands, `intrude` is refused
wherever the access control says so and gets its harmless control message through where its link is up
(so a refusal cannot pass for a dead link)."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from deploy_support import REPO_ROOT, Unit, client_config, make_certs

from forksense.can.dbc import Reason
from forksense.contracts import codec
from forksense.contracts.messages import Header, SafetyCommand, SafetyState

pytestmark = pytest.mark.integration


def probe(*args: str) -> subprocess.Popen:
    env = {"PYTHONPATH": str(REPO_ROOT), "PYTHONUNBUFFERED": "1", "PATH": "/usr/bin:/bin"}
    argv = [sys.executable, "-m", "services.launcher.deploy_probe", *args]
    return subprocess.Popen(argv, cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE, text=True)


def publish_commands(connect: str, stop: threading.Event, hz: float = 50.0) -> None:
    import zenoh

    with zenoh.open(client_config(connect)) as session:
        cmd = SafetyCommand(
            header=Header(source="safety"),
            state=SafetyState.SAFETY_STATE_STOP,
            reason_bits=int(Reason.NO_INPUT),
        )
        while not stop.is_set():
            session.put("fk/fk1/safety/command", codec.encode(cmd))
            time.sleep(1 / hz)


def test_watch_reports_rate_and_state(routers: dict[str, Unit]) -> None:
    stop = threading.Event()
    watcher = probe("watch", "--connect", routers["safety"].tcp, "--duration", "4", "--timeout", "10")
    pub = threading.Thread(target=publish_commands, args=(routers["safety"].tcp, stop))
    pub.start()
    try:
        out, _ = watcher.communicate(timeout=30)
    finally:
        stop.set()
        pub.join()
    lines = [line.split() for line in out.splitlines()]
    assert [w[0] for w in lines][:2] == ["ready", "first"]
    first = dict(f.split("=", 1) for f in lines[1][2:])
    assert first == {"state": "STOP", "reasons": "NO_INPUT"}
    rates = [float(dict(f.split("=", 1) for f in w[2:])["hz"]) for w in lines if w[0] == "window"]
    assert len(rates) >= 3 and max(rates) > 20, rates  # a sleeping 50 Hz loop on a shared box


def test_intruder_refused_where_the_access_control_says(routers: dict[str, Unit], certs: Path) -> None:
    make_certs(certs, "intruder")  # signed by the vehicle CA, a name no router knows
    sensor, gpu, safety = routers["sensor"], routers["gpu"], routers["safety"]
    watcher = probe("watch", "--connect", safety.tcp, "--duration", "8", "--timeout", "10")
    assert watcher.stdout is not None and watcher.stdout.readline().startswith("ready ")
    ca = f"ca={certs / 'ca.pem'}"
    paths = {
        "sensor_tcp": sensor.tcp,
        "gpu_tcp": gpu.tcp,
        "gpu_identity": f"{safety.tls},cert={certs / 'gpu'},{ca}",
        "unknown_name": f"{safety.tls},cert={certs / 'intruder'},{ca}",
        "no_certificate": f"{safety.tls},{ca}",
    }
    argv = ["intrude", "--seconds", "3"] + [a for n, e in paths.items() for a in ("--path", f"{n}={e}")]
    result = probe(*argv).communicate(timeout=60)[0]
    out = watcher.communicate(timeout=30)[0]
    sessions = {w[1].removeprefix("path="): w[2] for w in map(str.split, result.splitlines())}
    assert sessions["no_certificate"].startswith("session=refused"), sessions
    assert all(
        sessions[n] == "session=open" for n in ("sensor_tcp", "gpu_tcp", "gpu_identity", "unknown_name")
    ), sessions
    controls = {
        line.split()[2].removeprefix("key=fk/fk1/intruder/")
        for line in out.splitlines()
        if line.startswith("intruder_control")
    }
    assert controls == {"sensor_tcp", "gpu_tcp", "gpu_identity"}, out  # unknown_name: default deny
    assert "intruder_leak" not in out
