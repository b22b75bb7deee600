"""Helpers of the deployment tests: certificates from the shipped script, the unit routers of
deploy/graphs/vehicle_3unit.yaml as real processes from the shipped configs, client configs (free ports,
waiting and stopping come from tests/helpers.py)."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from helpers import free_ports, port_open, stop_all, wait_for

REPO_ROOT = Path(__file__).resolve().parents[2]
MAKE_CERTS = REPO_ROOT / "deploy" / "certs" / "make_certs.sh"
ZENOH_DIR = REPO_ROOT / "deploy" / "zenoh"
UNITS = ("sensor", "gpu", "safety")
# Who connects to whom, as in the graph: gpu -> sensor, safety -> sensor and gpu (a full mesh).
CONNECTS = {"sensor": [], "gpu": ["sensor"], "safety": ["sensor", "gpu"]}
SHIPPED_CERT_DIR = "deploy/certs/generated/"


def make_certs(out: Path, *units: str) -> Path:
    if shutil.which("openssl") is None:
        pytest.skip("openssl not installed: the certificate script needs it")
    subprocess.run(["bash", str(MAKE_CERTS), str(out), *units], check=True, capture_output=True, timeout=60)
    return out


@dataclass
class Unit:
    name: str
    tcp_port: int  # the unit's own services (clients)
    tls_port: int  # the other units' routers

    @property
    def tcp(self) -> str:
        return f"tcp/127.0.0.1:{self.tcp_port}"

    @property
    def tls(self) -> str:
        return f"tls/localhost:{self.tls_port}"


def router_config_with_certs(unit: str, certs: Path, out_dir: Path) -> Path:
    """The shipped router config with its certificate paths pointed at `certs` (nothing else changes)."""
    text = (ZENOH_DIR / f"router_{unit}.json5").read_text()
    assert SHIPPED_CERT_DIR in text, f"router_{unit}.json5 no longer reads {SHIPPED_CERT_DIR}"
    path = out_dir / f"router_{unit}.json5"
    path.write_text(text.replace(SHIPPED_CERT_DIR, f"{certs}/"))
    return path


def wait_listening(port: int, proc: subprocess.Popen, timeout_s: float = 15.0) -> None:
    if not wait_for(lambda: proc.poll() is not None or port_open(port), timeout_s, poll_s=0.1):
        raise RuntimeError(f"router did not listen on {port} within {timeout_s} s")
    if proc.poll() is not None:
        raise RuntimeError(f"router exited with {proc.returncode}: {proc.stderr.read()}")


@contextlib.contextmanager
def unit_routers(certs: Path, cfg_dir: Path) -> Iterator[dict[str, Unit]]:
    """The three unit routers as `python -m services.launcher.router` processes on free loopback ports."""
    ports = iter(free_ports(2 * len(UNITS)))
    units = {u: Unit(u, next(ports), next(ports)) for u in UNITS}
    procs: list[subprocess.Popen] = []
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), "PYTHONUNBUFFERED": "1"}
    try:
        for name, unit in units.items():
            argv = [sys.executable, "-m", "services.launcher.router"]
            argv += ["--config", str(router_config_with_certs(name, certs, cfg_dir))]
            argv += ["--listen", unit.tcp, "--listen", unit.tls]
            for other in CONNECTS[name]:
                argv += ["--connect", units[other].tls]
            procs.append(subprocess.Popen(argv, cwd=REPO_ROOT, env=env, stderr=subprocess.PIPE, text=True))
            wait_listening(unit.tls_port, procs[-1])
        yield units
    finally:
        stop_all(procs)


def client_config(connect: str, certs: Path | None = None, cert_name: str | None = None, ca: bool = True):
    """A Zenoh client config: plain TCP, or TLS with the CA of `certs` and the key pair `cert_name`."""
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([connect]))
    c.insert_json5("connect/timeout_ms", "2000")  # a refused handshake ends the open at this
    if certs is not None:
        tls: dict[str, object] = {"enable_mtls": True, "verify_name_on_connect": True}
        if ca:
            tls["root_ca_certificate"] = str(certs / "ca.pem")
        if cert_name:
            tls["connect_private_key"] = str(certs / f"{cert_name}.key")
            tls["connect_certificate"] = str(certs / f"{cert_name}.pem")
        c.insert_json5("transport/link/tls", json.dumps(tls))
    return c
