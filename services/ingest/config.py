"""Ingest service config (deploy/config/ingest_*.yaml): one sensor id and its source.

A simulated source renders the sensor at its mount in the mounts file (deploy/config/mounts.yaml);
a sensor missing there is a config error at load, before any process starts.
"""

from __future__ import annotations

from pydantic import Field, model_validator

from forksense.config import ServiceSettings
from forksense.lidar.mounts import mount_of
from services.ingest.sources import SimSource, SourceSettings


class IngestSettings(ServiceSettings):
    sensor: str = Field("front", pattern=r"^[A-Za-z0-9_-]+$")
    source: SourceSettings = SimSource()
    # No scan for this long: Health status says the sensor is silent (nothing stale is ever published).
    silent_after_ms: int = Field(500, gt=0)
    publish_truth: bool = (
        True  # simulated and labelled sources: ground truth on fk/{vehicle}/sim/truth/{sensor}
    )

    @model_validator(mode="after")
    def _sim_sensor_is_mounted(self) -> IngestSettings:
        if isinstance(self.source, SimSource):
            mount_of(self.sensor, self.source.mounts_file)  # MountsError (a ValueError) names the file
        return self
