"""compose.yaml and the systemd units run the processes of deploy/graphs/vehicle_3unit.yaml: the same
services with the same command lines as the launcher's (services.launcher.graph.service_argv), the GPU
reservation on inference, the CAN bus (host network, socketcan) on safety, and one router per unit with its
own key only. No Docker engine or systemd runs here: the files are parsed."""

from __future__ import annotations

import configparser

import pytest
import yaml

from forksense.paths import REPO_ROOT
from services.launcher.graph import Graph, load_graph, service_argv

INSTALL = "/opt/forksense"
GRAPH_PATH = REPO_ROOT / "deploy" / "graphs" / "vehicle_3unit.yaml"
SYSTEMD = REPO_ROOT / "deploy" / "systemd"


@pytest.fixture(scope="module")
def graph() -> Graph:
    return load_graph(GRAPH_PATH)


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((REPO_ROOT / "compose.yaml").read_text())["services"]


def installed_argv(graph: Graph, name: str) -> list[str]:
    """The launcher's command line of a service, with the repository at its install path."""
    spec = next(s for s in graph.services if s.name == name)
    return [a.replace(str(REPO_ROOT), INSTALL) for a in service_argv(graph, spec)]


def test_compose_runs_every_graph_service_and_one_router_per_unit(graph: Graph, compose: dict) -> None:
    expected = {s.name for s in graph.services} | {f"router_{u.name}" for u in graph.units}
    assert set(compose) == expected


def test_compose_commands_are_the_launchers(graph: Graph, compose: dict) -> None:
    for spec in graph.services:
        svc = compose[spec.name]
        assert svc["command"] == installed_argv(graph, spec.name), spec.name
        assert svc["network_mode"] == "host", f"{spec.name}: the shipped endpoints are loopback"
        assert f"router_{spec.unit}" in svc["depends_on"]
        dockerfile = REPO_ROOT / svc["build"]["dockerfile"]
        assert dockerfile.is_file() and dockerfile.parent == REPO_ROOT / "deploy" / "docker"


def test_compose_routers_use_the_unit_configs_and_only_their_own_key(graph: Graph, compose: dict) -> None:
    for unit in graph.units:
        router = compose[f"router_{unit.name}"]
        assert router["image"].startswith("eclipse/zenoh:")
        assert router["command"] == ["-c", f"{INSTALL}/{unit.router.config}"]
        assert router["working_dir"] == INSTALL  # the configs' certificate paths are relative to it
        keys = [v for v in router["volumes"] if ".key:" in v]
        assert keys == [
            f"./deploy/certs/generated/{unit.name}.key:{INSTALL}/deploy/certs/generated/{unit.name}.key:ro"
        ]


def test_compose_inference_reserves_the_gpu(compose: dict) -> None:
    devices = compose["inference"]["deploy"]["resources"]["reservations"]["devices"]
    assert any(d["driver"] == "nvidia" and "gpu" in d["capabilities"] for d in devices)
    assert compose["inference"]["build"]["dockerfile"].endswith("Dockerfile.gpu")
    assert not [s for s, v in compose.items() if s != "inference" and "deploy" in v], (
        "only inference has a GPU"
    )


def test_compose_safety_has_the_can_bus(compose: dict) -> None:
    safety = compose["safety"]
    assert safety["network_mode"] == "host"  # socketcan can0 lives in the host's network namespace
    command = safety["command"]
    assert 'can.interface="socketcan"' in command and 'can.channel="can0"' in command


def test_images_never_contain_certificates() -> None:
    for dockerfile in (REPO_ROOT / "deploy" / "docker").glob("Dockerfile*"):
        if dockerfile.suffix == ".dockerignore":
            continue
        text = dockerfile.read_text()
        assert "COPY deploy/certs" not in text and "COPY deploy " not in text and "COPY . " not in text
        ignore = (dockerfile.parent / f"{dockerfile.name}.dockerignore").read_text().split()
        assert "**/*.key" in ignore and "deploy/certs/" in ignore


def unit_file(name: str) -> configparser.ConfigParser:
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str  # keys are case-sensitive in systemd
    parser.read(SYSTEMD / name)
    return parser


# Service name in the graph -> (systemd unit, instance). Written out: one template per service kind.
SYSTEMD_UNITS = {
    "ingest_front": ("forksense-ingest@.service", "front"),
    "ingest_rear_down": ("forksense-ingest@.service", "rear_down"),
    "preprocess_front": ("forksense-preprocess@.service", "front"),
    "preprocess_rear_down": ("forksense-preprocess@.service", "rear_down"),
    "recorder": ("forksense-recorder.service", None),
    "inference": ("forksense-inference.service", None),
    "safety": ("forksense-safety.service", None),
}


def exec_argv(unit: str, instance: str | None) -> list[str]:
    cmd = unit_file(unit)["Service"]["ExecStart"].replace("${FORKSENSE_VEHICLE}", "fk1")
    return cmd.replace("%i", instance or "").split()


def test_systemd_has_a_unit_for_every_graph_service(graph: Graph) -> None:
    assert {s.name for s in graph.services} == set(SYSTEMD_UNITS)
    assert {p.name for p in SYSTEMD.glob("*.service")} == {u for u, _ in SYSTEMD_UNITS.values()} | {
        "forksense-router@.service"
    }


@pytest.mark.parametrize("name", sorted(SYSTEMD_UNITS))
def test_systemd_unit_runs_the_graph_module_on_its_units_router(graph: Graph, name: str) -> None:
    unit, instance = SYSTEMD_UNITS[name]
    spec = next(s for s in graph.services if s.name == name)
    service = unit_file(unit)["Service"]
    assert service["Restart"] == "on-failure" and service["WorkingDirectory"] == INSTALL
    argv = exec_argv(unit, instance)
    assert argv[:3] == [f"{INSTALL}/.venv/bin/python", "-m", spec.module]
    connect = argv[argv.index("--zenoh-connect") + 1]
    assert [connect] == graph.unit(spec.unit).connect_endpoints()
    assert "zenoh.mode=client" in argv
    config = argv[argv.index("--config") + 1]
    if name.startswith("ingest_"):  # a sensor's UDP ports and metadata are site config
        assert config == f"/etc/forksense/ingest_{instance}.yaml" and f"sensor={instance}" in argv
    else:
        assert config == f"{INSTALL}/{spec.config}" or config == str(spec.config)
        for key, value in spec.set.items():
            assert f"{key}={value}" in argv


def test_systemd_router_template_serves_each_unit(graph: Graph) -> None:
    service = unit_file("forksense-router@.service")["Service"]
    assert service["Restart"] == "on-failure"
    for unit in graph.units:
        argv = service["ExecStart"].replace("%i", unit.name).split()
        assert argv[1:4] == ["-m", "services.launcher.router", "--config"]
        assert argv[4] == str(unit.router.config)


def test_the_recorder_gets_the_lowest_cpu_share_in_both_deployments(compose: dict) -> None:
    """Under Docker or systemd the cgroup decides the recorder's CPU share, not the autogroup nice value
    the service sets itself: both ask for about nice 19's weight against the pipeline's services."""
    assert compose["recorder"]["cpu_shares"] <= 16
    assert all("cpu_shares" not in s for name, s in compose.items() if name != "recorder")
    service = unit_file("forksense-recorder.service")["Service"]
    assert int(service["CPUWeight"]) == 1 and int(service["Nice"]) == 19
    others = [u for u, _ in SYSTEMD_UNITS.values() if u != "forksense-recorder.service"]
    assert all("CPUWeight" not in unit_file(u)["Service"] for u in others)
