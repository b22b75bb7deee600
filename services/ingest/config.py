"""Ingest service config (deploy/config/ingest_*.yaml): one sensor id and its source."""

from __future__ import annotations

from pydantic import Field

from services.common.config import ServiceSettings
from services.ingest.sources import SimSource, SourceSettings


class IngestSettings(ServiceSettings):
    sensor: str = Field("front", pattern=r"^[A-Za-z0-9_-]+$")
    source: SourceSettings = SimSource()
    # No scan for this long: Health status says the sensor is silent (nothing stale is ever published).
    silent_after_ms: int = Field(500, gt=0)
    publish_truth: bool = (
        True  # simulated and labelled sources: ground truth on fk/{vehicle}/sim/truth/{sensor}
    )
