"""The preprocess service's config (deploy/config/preprocess_*.yaml): strict pydantic, units in names.

The sensor -> vehicle pose (ISO 8855, origin rear axle centre) is the sensor's entry in `mounts_file`
(deploy/config/mounts.yaml, the one file of extrinsics that the simulator, `forksense preprocess` and
the recorder read too); a sensor missing there is a config error at load. `input` is the
model card's input section; the inference service and the shipped card must agree with it.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, PrivateAttr, model_validator

from forksense.config import ConfigError, ServiceSettings
from forksense.contracts.modelcard import CardError, InputSpec, read_card
from forksense.lidar.mounts import DEFAULT_MOUNTS_FILE, Mount, mount_of


class PreprocessConfig(ServiceSettings):
    sensor: str = Field("front", pattern=r"^[A-Za-z0-9_-]+$")
    mounts_file: Path = DEFAULT_MOUNTS_FILE  # relative: from the repository root
    input: InputSpec = InputSpec()  # normals method and depth-jump thresholds: input.normals*
    model_card: Path | None = None  # if set, `input` is checked against this card at start
    max_invalid_fraction: float = Field(0.01, ge=0, le=1)  # more NaN/inf pixels than this: Frame invalid
    metadata_timeout_s: float = Field(1.0, gt=0)  # waiting for .../info
    _mount: Mount | None = PrivateAttr(None)

    @model_validator(mode="after")
    def _mounted(self) -> PreprocessConfig:
        self._mount = mount_of(self.sensor, self.mounts_file)  # MountsError (a ValueError) names the file
        return self

    @property
    def mount(self) -> Mount:
        """This sensor's entry in the mounts file (read once, when the config is validated)."""
        assert self._mount is not None
        return self._mount


def check_card(cfg: PreprocessConfig) -> None:
    """ConfigError unless the configured model card (if any) expects exactly this input."""
    if cfg.model_card is None:
        return
    try:
        card = read_card(cfg.model_card)
    except CardError as exc:
        raise ConfigError(str(exc)) from None
    problems = card.mismatches(cfg.input)
    if problems:
        raise ConfigError(
            f"{cfg.model_card}: card does not match the preprocessing input: {'; '.join(problems)}"
        )
