"""compose.yaml, deploy/compose.vehicle.yaml, the Dockerfiles and the systemd units run the processes of
the graphs: compose.yaml is deploy/graphs/vehicle_3unit_sim.yaml (what deploy/check_compose.sh runs),
compose.yaml with compose.vehicle.yaml on top is deploy/graphs/vehicle_3unit.yaml, so are the systemd
units; every command line is the launcher's (services.launcher.graph.service_argv). Each router gets its
own unit's key only, the images carry no key and no PyTorch. The files are parsed here;
deploy/check_compose.sh runs them on a Docker engine."""

from __future__ import annotations

import configparser
import re
import tomllib
from typing import Any

import pytest
import yaml

from forksense.paths import REPO_ROOT
from services.launcher.graph import Graph, load_graph, service_argv

INSTALL = "/opt/forksense"
GRAPHS = REPO_ROOT / "deploy" / "graphs"
DOCKER = REPO_ROOT / "deploy" / "docker"
SYSTEMD = REPO_ROOT / "deploy" / "systemd"
CERTS = "${FORKSENSE_CERTS:-./deploy/certs/generated}"


@pytest.fixture(scope="module")
def graph() -> Graph:
    return load_graph(GRAPHS / "vehicle_3unit.yaml")


@pytest.fixture(scope="module")
def sim_graph() -> Graph:
    return load_graph(GRAPHS / "vehicle_3unit_sim.yaml")


def read_compose(name: str) -> dict[str, Any]:
    return yaml.safe_load((REPO_ROOT / name).read_text())


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    return read_compose("compose.yaml")["services"]


def merge(base: Any, over: Any, key: str = "") -> Any:
    """compose's merge of an override file: mappings merge, `volumes` merge by container path, other
    sequences and scalars are replaced."""
    if isinstance(base, dict) and isinstance(over, dict):
        return {k: merge(base.get(k), over[k], k) if k in over else base[k] for k in base | over}
    if key == "volumes" and isinstance(base, list) and isinstance(over, list):
        target = {v.split(":")[1]: v for v in base} | {v.split(":")[1]: v for v in over}
        return list(target.values())
    return over


@pytest.fixture(scope="module")
def vehicle() -> dict[str, Any]:
    """compose.yaml with deploy/compose.vehicle.yaml on top, the services a plain `up` starts."""
    merged = merge(read_compose("compose.yaml"), read_compose("deploy/compose.vehicle.yaml"))["services"]
    return {name: s for name, s in merged.items() if not s.get("profiles")}


def installed_argv(graph: Graph, name: str) -> list[str]:
    """The launcher's command line of a service, with the repository at its install path."""
    spec = next(s for s in graph.services if s.name == name)
    return [a.replace(str(REPO_ROOT), INSTALL) for a in service_argv(graph, spec)]


def check_layout(graph: Graph, services: dict[str, Any]) -> None:
    assert set(services) == {s.name for s in graph.services} | {f"router_{u.name}" for u in graph.units}
    for spec in graph.services:
        svc = services[spec.name]
        assert svc["command"] == installed_argv(graph, spec.name), spec.name
        assert svc["network_mode"] == "host", f"{spec.name}: the shipped endpoints are loopback"
        assert svc["depends_on"] == [f"router_{spec.unit}"], spec.name
    for unit in graph.units:
        router = services[f"router_{unit.name}"]
        assert router["command"] == [
            "-m",
            "services.launcher.router",
            "--config",
            f"{INSTALL}/{unit.router.config}",
        ]
        assert router["working_dir"] == INSTALL  # the configs' certificate paths are relative to it
        assert router["network_mode"] == "host" and router["restart"] == "always"


def test_compose_is_the_simulated_three_unit_graph(sim_graph: Graph, compose: dict) -> None:
    check_layout(sim_graph, compose)
    assert {s["image"] for s in compose.values()} == {"forksense:edge"}  # every unit on the CPU image
    assert not [name for name, s in compose.items() if "deploy" in s], "no GPU reservation in the CPU layout"


def test_compose_with_the_vehicle_file_is_the_vehicle_graph(graph: Graph, vehicle: dict) -> None:
    check_layout(graph, vehicle)
    devices = vehicle["inference"]["deploy"]["resources"]["reservations"]["devices"]
    assert any(d["driver"] == "nvidia" and "gpu" in d["capabilities"] for d in devices)
    assert vehicle["inference"]["image"] == "forksense:gpu"
    assert not [s for s, v in vehicle.items() if s != "inference" and "deploy" in v], (
        "only inference has a GPU"
    )
    command = vehicle["safety"]["command"]  # socketcan can0 lives in the host's network namespace
    assert 'can.interface="socketcan"' in command and 'can.channel="can0"' in command
    for name in ("ingest_front", "ingest_rear_down"):  # the sensors' metadata files
        assert "/etc/forksense:/etc/forksense:ro" in vehicle[name]["volumes"]


def test_each_router_gets_its_own_units_files_and_nothing_else(compose: dict) -> None:
    """The unit's key pair and the CA certificate, read-only; never the CA's key, never another unit's."""
    for name, svc in compose.items():
        mounts = [v for v in svc.get("volumes", []) if v.startswith(CERTS)]
        if not name.startswith("router_"):
            assert not mounts, f"{name} must not see any certificate"
            continue
        unit, target = name.removeprefix("router_"), f"{INSTALL}/deploy/certs/generated"
        assert sorted(mounts) == sorted(
            f"{CERTS}/{f}:{target}/{f}:ro" for f in ("ca.pem", f"{unit}.pem", f"{unit}.key")
        ), name


def test_the_recorder_writes_to_a_volume(compose: dict) -> None:
    recorder = compose["recorder"]
    volume, target = recorder["volumes"][0].split(":")
    assert volume in read_compose("compose.yaml")["volumes"] and recorder["working_dir"] == target


def dockerfiles() -> list:
    return sorted(p for p in DOCKER.glob("Dockerfile*") if p.suffix != ".dockerignore")


@pytest.mark.parametrize("dockerfile", dockerfiles(), ids=lambda p: p.name)
def test_images_never_contain_certificates(dockerfile) -> None:
    text = dockerfile.read_text()
    assert "COPY deploy/certs" not in text and "COPY deploy " not in text and "COPY . " not in text
    for ignore in (DOCKER / f"{dockerfile.name}.dockerignore", REPO_ROOT / ".dockerignore"):
        patterns = ignore.read_text().split()  # the root file: the legacy builder of docker-compose 1.29
        assert "**/*.key" in patterns and "deploy/certs/" in patterns, ignore


@pytest.mark.parametrize("dockerfile", dockerfiles(), ids=lambda p: p.name)
def test_images_copy_every_package_of_the_project(dockerfile) -> None:
    """The Dockerfiles list the tree's directories one by one: a package added to pyproject.toml must be
    copied too, else the image fails at its first import."""
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())
    packages = {p.rstrip("*") for p in project["tool"]["setuptools"]["packages"]["find"]["include"]}
    copied = set(re.findall(r"^COPY (\S+) \./\1$", dockerfile.read_text(), re.M))
    assert packages <= copied, f"{dockerfile.name} does not copy {sorted(packages - copied)}"


def test_the_edge_lock_pins_every_dependency_and_no_pytorch() -> None:
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())
    lines = [x for x in (DOCKER / "requirements-edge.txt").read_text().splitlines() if x and x[0] != "#"]
    pins = {}
    for line in lines:
        pin, sha = line.split(" --hash=sha256:")  # one hash per file: pip --require-hashes
        name, version = pin.split("==")
        assert re.fullmatch(r"[0-9a-f]{64}", sha), line
        pins[re.sub(r"[-_.]+", "-", name.lower())] = version
    for dep in project["project"]["dependencies"] + project["build-system"]["requires"]:
        name = re.sub(r"[-_.]+", "-", re.split(r"[=<>!~ ]", dep)[0].lower())
        assert name in pins, f"{dep} missing: deploy/images.sh lock"
        if "==" in dep:
            assert pins[name] == dep.split("==")[1], f"{dep}: deploy/images.sh lock"
    assert not {"torch", "torchvision"} & set(pins), "PyTorch belongs to the train extra, not the edge image"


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


NICE_WEIGHT = {10: 110, 19: 15}  # the kernel's CFS weight of a nice value (nice 0: 1024)


def test_the_recorder_gets_the_lowest_cpu_share_in_both_deployments(compose: dict, sim_graph: Graph) -> None:
    """Under Docker or systemd the cgroup decides the recorder's CPU share, not the autogroup nice value
    the service sets itself: both ask for about nice 19's weight against the pipeline's services. A
    graph service's `nice` becomes its container's cpu_shares (the same weight)."""
    assert compose["recorder"]["cpu_shares"] <= 16
    assert compose["safety"]["cpu_shares"] >= 4096  # one host for all units: the 50 Hz sender first
    niced = {s.name: s.nice for s in sim_graph.services if s.nice}
    assert niced == {"inference": 10}
    for name, nice in niced.items():
        assert compose[name]["cpu_shares"] == NICE_WEIGHT[nice], name
    shared = ("recorder", "safety", *niced)
    assert all("cpu_shares" not in s for name, s in compose.items() if name not in shared)
    service = unit_file("forksense-recorder.service")["Service"]
    assert int(service["CPUWeight"]) == 1 and int(service["Nice"]) == 19
    others = [u for u, _ in SYSTEMD_UNITS.values() if u != "forksense-recorder.service"]
    assert all("CPUWeight" not in unit_file(u)["Service"] for u in others)
