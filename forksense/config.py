"""Config loading: YAML file -> strict pydantic model, with one-line errors naming the file and the key.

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
    # This process's own pool for publishing large payloads (runtime._ShmOut): ~8 frames. Every process
    # that reads them maps the pool, and its RSS counts the pages it has read (shared, not private).
    shm_publish_pool_mib: int = Field(48, ge=0)  # 0: publish as bytes


class HeapSettings(StrictModel):
    """glibc heap settings (node/heap.py); 0 keeps glibc's default. 32 MiB is glibc's limit."""

    mmap_threshold_mib: int = Field(32, ge=0, le=32)
    trim_threshold_mib: int = Field(32, ge=0)  # keeps a few 4-8 MB buffers; more only grows RSS
    arena_max: int = Field(2, ge=0, le=1024)  # each arena keeps up to the trim threshold: bound them
    report_every_s: float = Field(0.0, ge=0)  # > 0: log glibc's heap account this often (a soak's probe)


class ServiceSettings(StrictModel):
    vehicle: str = Field("fk1", pattern=r"^[A-Za-z0-9_-]+$")
    zenoh: ZenohSettings = ZenohSettings()
    health_period_ms: int = Field(1000, gt=0)
    log_level: str = "INFO"
    heap: HeapSettings = HeapSettings()


def format_validation_error(source: str, exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "<root>"
        msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
        parts.append(f"{loc}: {msg}")
    return f"{source}: " + "; ".join(parts)


def read_yaml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{p}: cannot read YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping at the top level")
    return data


def validate(model: type[T], data: dict[str, Any], source: str) -> T:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(source, exc)) from None


def load(model: type[T], path: str | Path | None, overrides: dict[str, Any] | None = None) -> T:
    """Read `path` (or start empty), apply dotted-key overrides, validate strictly."""
    data = read_yaml(path) if path else {}
    for dotted, value in (overrides or {}).items():
        node = data
        *parents, leaf = dotted.split(".")
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = value
    return validate(model, data, str(path) if path else "<defaults>")
