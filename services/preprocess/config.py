"""The preprocess service's config (deploy/config/preprocess_*.yaml): strict pydantic, units in names.

`mount` is the sensor -> vehicle pose (ISO 8855, origin rear axle centre); the same YAML is the one
source of a sensor's extrinsics (`forksense preprocess --extrinsics` reads it too). `input` is the
model card's input section; the inference service and the shipped card must agree with it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import Field, field_validator

from services.common.config import ConfigError, ServiceSettings, StrictModel, read_yaml, validate
from services.common.lidar.geometry import PreprocessError, check_extrinsics, mount_transform
from services.common.lidar.normals import MAX_JUMP_M, REL_JUMP
from services.common.modelcard import InputSpec, ModelCard


class Mount(StrictModel):
    """Sensor -> vehicle pose: position and roll/pitch/yaw (+pitch tilts the sensor's x axis down),
    or a full 4x4 `matrix` instead."""

    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    matrix: tuple[tuple[float, float, float, float], ...] | None = None

    @field_validator("matrix")
    @classmethod
    def _rigid(cls, m):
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


class PreprocessConfig(ServiceSettings):
    sensor: str = Field("front", pattern=r"^[A-Za-z0-9_-]+$")
    mount: Mount = Mount()
    input: InputSpec = InputSpec()  # normals method = input.normals
    model_card: Path | None = None  # if set, `input` is checked against this card at start
    max_jump_m: float = Field(MAX_JUMP_M, gt=0)  # neighbours further apart in range have no shared normal
    rel_jump: float = Field(REL_JUMP, ge=0)  # ... plus this fraction of the range
    max_invalid_fraction: float = Field(0.01, ge=0, le=1)  # more NaN/inf pixels than this: Frame invalid
    metadata_timeout_s: float = Field(1.0, gt=0)  # waiting for .../info


def load_mount(path: str | Path) -> Mount:
    """The `mount` section of a preprocess config YAML (ConfigError naming the file otherwise)."""
    data = read_yaml(path)
    if "mount" not in data:
        raise ConfigError(f"{path}: no 'mount' section (sensor -> vehicle pose)")
    return validate(Mount, data["mount"], f"{path}: mount")


def check_card(cfg: PreprocessConfig) -> None:
    """ConfigError unless the configured model card (if any) expects exactly this input."""
    if cfg.model_card is None:
        return
    try:
        card = ModelCard.load(cfg.model_card)
    except (OSError, ValueError) as exc:
        raise ConfigError(
            f"{cfg.model_card}: model card cannot be read: {str(exc).splitlines()[0]}"
        ) from None
    problems = card.mismatches(cfg.input)
    if problems:
        raise ConfigError(
            f"{cfg.model_card}: card does not match the preprocessing input: {'; '.join(problems)}"
        )
