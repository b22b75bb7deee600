"""Sensor mounting poses (sensor -> vehicle, ISO 8855: origin rear axle centre, x forward, y left, z up).

One file holds them: deploy/config/mounts.yaml (`mounts: {sensor_id: {xyz_m, rpy_deg} or {matrix}}`).
The simulator (ingest), the preprocess service, `forksense preprocess` and the recorder all read it, so
the extrinsics that render a simulated scan are the ones that project it and the ones the viewer draws.
A relative path is taken from the repository root, whatever the working directory.

Pure: yaml and pydantic only (no Zenoh), so the simulator can use it. Errors are MountsError (a
ValueError) with one line naming the file; config loaders turn them into ConfigError.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from forksense.config import ConfigError, load
from forksense.lidar.geometry import PreprocessError, check_extrinsics, mount_transform
from forksense.paths import REPO_ROOT

DEFAULT_MOUNTS_FILE = Path("deploy/config/mounts.yaml")


class MountsError(ConfigError):
    """A mounts file that is missing, invalid, or lacks a sensor. The message is one line."""


class Mount(BaseModel):
    """Sensor -> vehicle pose: position and roll/pitch/yaw (+pitch tilts the sensor's x axis down),
    or a full 4x4 `matrix` instead."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    matrix: tuple[tuple[float, float, float, float], ...] | None = None

    @field_validator("matrix")
    @classmethod
    def _rigid(
        cls, m: tuple[tuple[float, float, float, float], ...] | None
    ) -> tuple[tuple[float, float, float, float], ...] | None:
        if m is not None:
            try:
                check_extrinsics(np.asarray(m))
            except PreprocessError as exc:
                raise ValueError(str(exc)) from None
        return m

    def transform(self) -> np.ndarray:
        if self.matrix is not None:
            return np.asarray(self.matrix, dtype=np.float64)
        return mount_transform(self.xyz_m, self.rpy_deg)


class MountsFile(BaseModel):
    model_config = ConfigDict(extra="forbid")
    mounts: dict[str, Mount] = Field(min_length=1)


def resolve(path: str | Path) -> Path:
    """An absolute path as given; a relative one from the repository root."""
    p = Path(path)
    return p if p.is_absolute() else REPO_ROOT / p


def load_mounts(path: str | Path = DEFAULT_MOUNTS_FILE) -> dict[str, Mount]:
    """sensor id -> Mount of a mounts file."""
    return load(MountsFile, resolve(path), error=MountsError, what="sensor mounts").mounts


def mount_of(sensor: str, path: str | Path = DEFAULT_MOUNTS_FILE) -> Mount:
    """The mount of one sensor; MountsError naming the file and the sensors it has otherwise."""
    mounts = load_mounts(path)
    if sensor not in mounts:
        raise MountsError(f"{resolve(path)}: no mount for sensor {sensor!r} (has {sorted(mounts)})")
    return mounts[sensor]
