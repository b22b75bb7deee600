"""Graph files (deploy/graphs/*.yaml): which processes run on which compute unit, with what config.

A graph names the vehicle, its compute units (each with its own Zenoh router) and the services. Every
service is its own OS process: `python -m <module> --config <config> --set k=v ... --zenoh-connect
<its unit's router>`. The launcher validates the graph and every service's config before it starts
anything; a bad file stops it with one line naming the file and the key.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, model_validator

from forksense.config import ConfigError, StrictModel, read_yaml, validate
from forksense.paths import REPO_ROOT


class RestartPolicy(StrictModel):
    policy: Literal["always", "on-failure", "never"] = "on-failure"
    backoff_initial_ms: int = Field(500, gt=0)
    backoff_max_ms: int = Field(10_000, gt=0)
    max_restarts: int = Field(50, ge=0)  # then the launcher gives up on that service


class ServiceSpec(StrictModel):
    name: str = Field(pattern=r"^[a-z0-9_]+$")
    module: str  # a module with main(argv) -> int, e.g. services.ingest.service
    config: Path | None = None
    set: dict[str, Any] = {}  # config overrides (dotted keys), applied with --set
    unit: str = "local"
    restart: RestartPolicy = RestartPolicy()
    stop_timeout_ms: int = Field(5000, gt=0)
    env: dict[str, str] = {}
    # CPU priority: > 0 makes the process (its scheduling autogroup, where the kernel has them) yield to
    # the others. A CPU-only unit gives the network's inference a high value: the labels only add
    # restriction, the geometric path (ingest, preprocess, safety) must stay fresh.
    nice: int = Field(0, ge=0, le=19)


class RouterSpec(StrictModel):
    config: Path | None = None  # default deploy/zenoh/router.json5
    listen: list[str] = ["tcp/127.0.0.1:7447"]
    connect: list[str] = []  # routers of the other units


class UnitSpec(StrictModel):
    name: str = Field(pattern=r"^[a-z0-9_]+$")
    router: RouterSpec = RouterSpec()
    # Endpoints the unit's services connect to (default: the router's first listen endpoint). With mTLS
    # between units, services still reach their own router over loopback TCP.
    service_connect: list[str] | None = None

    def connect_endpoints(self) -> list[str]:
        return self.service_connect or self.router.listen[:1]


class Graph(StrictModel):
    name: str
    description: str = ""
    vehicle: str = "fk1"
    # The model the graph runs. Model-coupled parameters ship with the model: the launcher gives the
    # card's input section to every preprocess and inference service and the file to inference.
    model: Path | None = None
    units: list[UnitSpec] = [UnitSpec(name="local")]
    services: list[ServiceSpec]

    @model_validator(mode="after")
    def _check(self) -> Graph:
        units = {u.name for u in self.units}
        names = [s.name for s in self.services]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"service names must be unique: {dupes}")
        for s in self.services:
            if s.unit not in units:
                raise ValueError(f"service {s.name!r} runs on unknown unit {s.unit!r}")
        return self

    def unit(self, name: str) -> UnitSpec:
        return next(u for u in self.units if u.name == name)


def resolve(path: Path | None) -> Path | None:
    """Paths in graphs are relative to the repository root (or absolute)."""
    if path is None or path.is_absolute():
        return path
    return REPO_ROOT / path


def load_graph(path: str | Path) -> Graph:
    data = read_yaml(path)
    graph = validate(Graph, data, str(path))
    for s in graph.services:
        cfg = resolve(s.config)
        if cfg is not None and not cfg.is_file():
            raise ConfigError(f"{path}: services.{s.name}.config: no such file {s.config}")
    return graph


MODEL_USERS = {"services.preprocess.service": False, "services.inference.service": True}


def model_overrides(graph: Graph, model: Path | None = None) -> dict[str, dict[str, Any]]:
    """--set overrides that make preprocessing and inference agree with the model card."""
    from forksense.contracts.modelcard import CardError, card_path, read_card

    path = resolve(model or graph.model)
    if path is None:
        return {}
    if not path.is_file():
        raise ConfigError(f"{path}: no such model file")
    if not card_path(path).is_file():
        raise ConfigError(f"{path}: its model card {card_path(path).name} is missing beside it")
    try:
        card = read_card(card_path(path))
    except CardError as exc:
        raise ConfigError(str(exc)) from None
    spec = card.input.model_dump(mode="json")
    out: dict[str, dict[str, Any]] = {}
    for s in graph.services:
        if s.module in MODEL_USERS:
            out[s.name] = {"input": spec}
            if MODEL_USERS[s.module]:
                out[s.name]["runtime.model_path"] = str(path)
    return out


def config_model(module_name: str) -> type[StrictModel] | None:
    """The pydantic settings model a service module declares as CONFIG_MODEL (None if it has none)."""
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise ConfigError(f"cannot import service module {module_name}: {exc}") from None
    if not hasattr(module, "main"):
        raise ConfigError(f"service module {module_name} has no main(argv)")
    return getattr(module, "CONFIG_MODEL", None)


def check_service_configs(graph: Graph, graph_path: str | Path) -> None:
    """Validate every service's config file plus its overrides, before any process starts."""
    from forksense.config import load

    for s in graph.services:
        model = config_model(s.module)
        if model is None:
            continue
        overrides = {"vehicle": graph.vehicle, **s.set}
        try:
            load(model, resolve(s.config), overrides)
        except ConfigError as exc:
            raise ConfigError(f"{graph_path}: service {s.name}: {exc}") from None


def service_argv(graph: Graph, spec: ServiceSpec, extra_set: dict[str, Any] | None = None) -> list[str]:
    """The command line of one service process (after the Python interpreter)."""
    import json

    argv = ["-m", spec.module]
    cfg = resolve(spec.config)
    if cfg is not None:
        argv += ["--config", str(cfg)]
    for key, value in {"vehicle": graph.vehicle, **spec.set, **(extra_set or {})}.items():
        argv += ["--set", f"{key}={json.dumps(value)}"]
    for endpoint in graph.unit(spec.unit).connect_endpoints():
        argv += ["--zenoh-connect", endpoint]
    return argv


def service_sets(items: list[str], graph: Graph) -> dict[str, dict[str, Any]]:
    """`--set SERVICE:KEY=VALUE` items -> {service: {dotted key: value}}; the value is read as YAML. A
    service the graph does not have, or a malformed item, is a one-line ConfigError (a key the service's
    config does not have is caught by check_service_configs, also in one line)."""
    from forksense.config import parse_override

    names = [s.name for s in graph.services]
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        service, sep, rest = item.partition(":")
        if not sep or not service:
            raise ConfigError(f"--set {item!r}: expected SERVICE:KEY=VALUE, e.g. recorder:grpc.mode=serve")
        if service not in names:
            raise ConfigError(
                f"--set {item!r}: no service {service!r} in graph {graph.name} ({', '.join(names)})"
            )
        key, value = parse_override(rest)
        out.setdefault(service, {})[key] = value
    return out
