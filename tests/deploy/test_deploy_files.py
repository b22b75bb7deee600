"""Static checks of the deployment files: graphs load and their configs validate, shipped Zenoh configs
stay on loopback without multicast, the unit routers' endpoints and access control agree with the graphs,
and the certificate script makes what the routers need (no private key is ever tracked)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
import zenoh
from deploy_support import UNITS, make_certs

from forksense.paths import REPO_ROOT
from services.launcher.graph import check_service_configs, load_graph

GRAPHS = sorted((REPO_ROOT / "deploy" / "graphs").glob("*.yaml"))
ZENOH_FILES = sorted((REPO_ROOT / "deploy" / "zenoh").glob("*.json5"))
THREE_UNIT_GRAPHS = [
    REPO_ROOT / "deploy" / "graphs" / f for f in ("vehicle_3unit.yaml", "vehicle_3unit_sim.yaml")
]


def zenoh_json(path: Path, key: str):
    return json.loads(zenoh.Config.from_file(str(path)).get_json(key))


def endpoints(value) -> list[str]:
    """listen/connect endpoints: a list, or a per-mode map of lists."""
    return value if isinstance(value, list) else [e for v in (value or {}).values() for e in v]


@pytest.mark.parametrize("path", GRAPHS, ids=lambda p: p.name)
def test_graph_loads_and_its_service_configs_validate(path: Path) -> None:
    graph = load_graph(path)
    check_service_configs(graph, path)
    assert graph.services


@pytest.mark.parametrize("path", ZENOH_FILES, ids=lambda p: p.name)
def test_zenoh_config_is_loopback_only_without_multicast(path: Path) -> None:
    assert zenoh_json(path, "scouting/multicast/enabled") is False
    for e in endpoints(zenoh_json(path, "listen/endpoints")) + endpoints(
        zenoh_json(path, "connect/endpoints")
    ):
        host = e.split("/", 1)[1].rsplit(":", 1)[0]
        assert host in ("127.0.0.1", "localhost"), f"{path.name}: {e} is not loopback"


@pytest.mark.parametrize("unit", UNITS)
def test_unit_router_config_matches_the_graphs(unit: str) -> None:
    path = REPO_ROOT / "deploy" / "zenoh" / f"router_{unit}.json5"
    assert zenoh_json(path, "mode") == "router"
    assert zenoh_json(path, "scouting/gossip/enabled") is False  # gossip would leak plain-TCP endpoints
    tls = zenoh_json(path, "transport/link/tls")
    assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
    for key in ("listen_private_key", "connect_private_key"):
        assert tls[key] == f"deploy/certs/generated/{unit}.key"
    listen = zenoh_json(path, "listen/endpoints")
    connect = zenoh_json(path, "connect/endpoints")
    assert all(e.startswith("tls/") for e in connect), "routers link to each other over TLS only"
    for graph_path in THREE_UNIT_GRAPHS:
        spec = load_graph(graph_path).unit(unit)
        assert spec.router.config == Path(f"deploy/zenoh/router_{unit}.json5")
        assert (spec.router.listen, spec.router.connect) == (listen, connect), graph_path.name
        assert spec.connect_endpoints() == [e for e in listen if e.startswith("tcp/127.0.0.1:")]


def denied_keys(path: Path) -> dict[str, set[str]]:
    """Per subject id: the key expressions its ingress put is denied on (allow_all must apply as well)."""
    acl = zenoh_json(path, "access_control")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    out: dict[str, set[str]] = {}
    for policy in acl["policies"]:
        assert "allow_all" in policy["rules"]
        for subject in policy["subjects"]:
            for rid in policy["rules"]:
                r = rules[rid]
                if r["permission"] == "deny" and "put" in r["messages"] and "ingress" in r["flows"]:
                    out.setdefault(subject, set()).update(r["key_exprs"])
                else:
                    out.setdefault(subject, set())
    return out


# Written out by hand from the access rules (docs/design.md): who may publish what, seen from every router.
PUBLISHERS = {"fk/*/safety/**": {"safety"}, "fk/*/can/**": {"safety"}, "fk/*/lidar/*/scan": {"sensor"}}


@pytest.mark.parametrize("unit", UNITS)
def test_router_access_control_lets_only_the_owning_unit_publish(unit: str) -> None:
    path = REPO_ROOT / "deploy" / "zenoh" / f"router_{unit}.json5"
    denied = denied_keys(path)
    subject_unit = {"own_services": unit, **{f"unit_{u}": u for u in UNITS if u != unit}}
    assert set(denied) == set(subject_unit), (
        "one subject per unit: own services, the other units' certificates"
    )
    subjects = {s["id"]: s for s in zenoh_json(path, "access_control")["subjects"]}
    assert subjects["own_services"]["link_protocols"] == ["tcp"]
    for sid, u in subject_unit.items():
        if sid != "own_services":
            assert subjects[sid]["cert_common_names"] == [u] and subjects[sid]["link_protocols"] == ["tls"]
        for key, owners in PUBLISHERS.items():
            assert (key not in denied[sid]) == (u in owners), f"{path.name}: {sid} on {key}"


def test_private_keys_are_ignored_by_git() -> None:
    paths = ["deploy/certs/generated/sensor.key", "deploy/certs/generated/ca.pem", "deploy/certs/x.key"]
    out = subprocess.run(["git", "check-ignore", *paths], cwd=REPO_ROOT, capture_output=True, text=True)
    assert out.stdout.split() == paths
    tracked = subprocess.run(
        ["git", "ls-files", "deploy/certs"], cwd=REPO_ROOT, capture_output=True, text=True
    )
    assert not [p for p in tracked.stdout.split() if p.endswith((".key", ".pem"))]


def test_make_certs_gives_each_unit_its_name_and_both_key_usages(tmp_path: Path) -> None:
    certs = make_certs(tmp_path, "sensor", "safety")
    assert sorted(p.name for p in certs.glob("*.pem")) == ["ca.pem", "safety.pem", "sensor.pem"]
    for unit in ("sensor", "safety"):
        text = subprocess.run(
            [
                "openssl",
                "x509",
                "-in",
                str(certs / f"{unit}.pem"),
                "-noout",
                "-subject",
                "-ext",
                "subjectAltName,extendedKeyUsage",
            ],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        assert f"CN = {unit}" in text or f"CN={unit}" in text
        assert "DNS:localhost" in text and "TLS Web Server Authentication" in text
        assert "TLS Web Client Authentication" in text
        assert (certs / f"{unit}.key").stat().st_mode & 0o077 == 0, "private key readable by others"
    # the CA's key is not among what a unit is given: it stays in OUT_DIR-ca
    assert not (certs / "ca.key").exists()
    ca_key = certs.parent / f"{certs.name}-ca" / "ca.key"
    assert ca_key.exists() and ca_key.stat().st_mode & 0o077 == 0
    bad = subprocess.run(
        ["bash", str(REPO_ROOT / "deploy/certs/make_certs.sh"), str(tmp_path), "Bad Name"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "unit name" in bad.stderr
