"""Config loading: YAML file -> strict pydantic model, with one-line errors naming the file and the key.

`load` is the one loader of every YAML file the project reads into a model (service configs, graphs,
mounts, scenarios, training configs); each caller may name its own error class (a ConfigError) and what
the file is. Errors are one line: `<file>: no such file (<what>)`, `<file>: cannot read
YAML at line L, column C: <problem>`, `<file>: <what> must be a mapping of keys`, or
`<file>: <key.path>: <problem>; ...` (an unexpected key is `unknown key`).

Every service config derives from ServiceSettings (vehicle id, Zenoh settings, health period).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

T = TypeVar("T", bound=BaseModel)


class ConfigError(ValueError):
    """A config file that is missing, unreadable or invalid. The message is one line."""


class StrictModel(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ZenohSettings(StrictModel):
    """How a service joins the Zenoh network. Endpoints given here override those of the file."""

    config_file: Path | None = None
    mode: Literal["peer", "client", "router"] = "peer"
    connect: list[str] | None = None
    listen: list[str] | None = None
    # zenoh's transport pool: payloads over 3 KiB that are not shared memory already are copied into it
    # (the large ones go through the publishing pool below). Readers map it too: RSS counts its pages.
    shm_pool_mib: int = Field(32, ge=16)
    shm_enabled: bool = True
    # This process's own pool for publishing large payloads (node/pubsub.py, ShmOut): ~8 frames. Every process
    # that reads them maps the pool, and its RSS counts the pages it has read (shared, not private).
    shm_publish_pool_mib: int = Field(48, ge=0)  # 0: publish as bytes


class HeapSettings(StrictModel):
    """glibc heap settings (node/heap.py); 0 keeps glibc's default. 32 MiB is glibc's limit."""

    mmap_threshold_mib: int = Field(32, ge=0, le=32)
    trim_threshold_mib: int = Field(32, ge=0)  # keeps a few 4-8 MB buffers; more only grows RSS
    arena_max: int = Field(2, ge=0, le=1024)  # each arena keeps up to the trim threshold: bound them
    report_every_s: float = Field(0.0, ge=0)  # > 0: log glibc's heap account this often (a soak's probe)


DEFAULT_VEHICLE = "fk1"  # the vehicle id where a config names none


class ServiceSettings(StrictModel):
    vehicle: str = Field(DEFAULT_VEHICLE, pattern=r"^[A-Za-z0-9_-]+$")  # every key starts fk/<vehicle>/
    zenoh: ZenohSettings = ZenohSettings()
    health_period_ms: int = Field(1000, gt=0)
    log_level: str = "INFO"
    heap: HeapSettings = HeapSettings()


def _named_loc(loc: tuple[int | str, ...], data: Any) -> str:
    """'services.safety.config' rather than 'services.7.config': list items with a name are named."""
    parts, node = [], data
    for p in loc:
        if isinstance(p, int) and isinstance(node, list) and 0 <= p < len(node):
            node = node[p]
            name = node.get("name") if isinstance(node, dict) else None
            parts.append(str(name) if isinstance(name, str) else str(p))
            continue
        node = node.get(p) if isinstance(node, dict) else None
        parts.append(str(p))
    return ".".join(parts) or "<root>"


def format_validation_error(source: str, exc: ValidationError, data: Any = None) -> str:
    parts = []
    for err in exc.errors():
        loc = _named_loc(tuple(err["loc"]), data)
        msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
        parts.append(f"{loc}: {msg}")
    return f"{source}: " + "; ".join(parts)


def _culprit(exc: ValidationError, overrides: dict[str, Any]) -> str | None:
    """The --set key the first error is about (its location is the key, inside it, or above it)."""
    loc = ".".join(str(p) for p in exc.errors()[0]["loc"])
    for key in overrides:
        if loc == key or loc.startswith(key + ".") or key.startswith(loc + "."):
            return key
    return None


def _yaml_problem(exc: yaml.YAMLError) -> str:
    """`at line L, column C: <problem>` (1-based, as editors count), or the error's first line."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    if mark is None:
        return problem
    return f"at line {mark.line + 1}, column {mark.column + 1}: {problem}"


def read_yaml(
    path: str | Path, error: type[ValueError] = ConfigError, what: str = "config"
) -> dict[str, Any]:
    """The mapping at the top of a YAML file; `error` with one line naming the file otherwise."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise error(f"{p}: no such file" + ("" if what == "config" else f" ({what})")) from None
    except OSError as exc:
        raise error(f"{p}: cannot read {what}: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise error(f"{p}: cannot read YAML {_yaml_problem(exc)}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise error(f"{p}: {what} must be a mapping of keys, not a {type(data).__name__}")
    return data


def validate(model: type[T], data: dict[str, Any], source: str, error: type[ValueError] = ConfigError) -> T:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise error(format_validation_error(source, exc, data)) from None


def parse_override(item: str) -> tuple[str, Any]:
    """ "grpc.mode=serve" -> ("grpc.mode", "serve"): a dotted key and its value read as YAML."""
    key, eq, text = item.partition("=")
    if not eq or not key.strip():
        raise ConfigError(f"--set {item!r}: expected KEY=VALUE (a dotted key, the value as YAML)")
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set {item!r}: value is not YAML: {str(exc).splitlines()[0]}") from None
    return key.strip(), value


def set_dotted(data: dict[str, Any], dotted: str, value: Any, source: str) -> None:
    """data[a][b][c] = value for "a.b.c". A parent that is absent or null in the file becomes a mapping
    (`grpc: null` + `grpc.mode=serve` gives `grpc: {mode: serve}`, the rest from the model's defaults);
    a parent that holds a value (a number, a list, a string) cannot take a key: ConfigError."""
    *parents, leaf = dotted.split(".")
    if not leaf or not all(parents):
        raise ConfigError(f"{source}: --set {dotted!r}: empty part in the dotted key")
    node, path = data, []
    for key in parents:
        path.append(key)
        if node.get(key) is None:
            node[key] = {}
        elif not isinstance(node[key], dict):
            where = ".".join(path)
            raise ConfigError(
                f"{source}: --set {dotted}: {where} is a {type(node[key]).__name__}, not a mapping"
            )
        node = node[key]
    node[leaf] = value


def load(
    model: type[T],
    path: str | Path | None,
    overrides: dict[str, Any] | None = None,
    error: type[ValueError] = ConfigError,
    what: str = "config",
) -> T:
    """Read `path` (or start empty), apply dotted-key overrides, validate strictly; `error` otherwise (an
    override of a key the model does not have is the same one-line `unknown key` error as one in the file)."""
    data = read_yaml(path, error, what) if path else {}
    source = str(path) if path else "<defaults>"
    for dotted, value in (overrides or {}).items():
        set_dotted(data, dotted, value, source)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        key = _culprit(exc, overrides or {})  # a bad override is blamed on --set, not on the file
        blame = f"--set {key}={overrides[key]!r}" if key is not None and overrides else source
        raise error(format_validation_error(blame, exc, data)) from None
