"""Recorder config: which keys to tap, where to write (rotated .rrd files, a live viewer on 127.0.0.1),
how much to decimate, the display geometry of the truck, and the mounts file whose sensor poses it draws
(deploy/config/mounts.yaml, the same one the simulator and the preprocessing use). Strict pydantic
(unknown keys rejected).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal
from urllib.parse import urlparse

import numpy as np
from pydantic import Field, PrivateAttr, field_validator, model_validator

from forksense.config import ServiceSettings, StrictModel
from forksense.lidar.mounts import DEFAULT_MOUNTS_FILE, mount_of

LOOPBACK_HOSTS = {"127.0.0.1", "localhost", "::1"}


class FileSinkConfig(StrictModel):
    """Rotated .rrd files: recording.rrd, recording.001.rrd, ... each one complete (static data re-logged)."""

    path: Path = Path("recording.rrd")
    rotate_mb: float | None = Field(512.0, gt=0)  # new file past this size; None = never by size
    rotate_s: float | None = Field(None, gt=0)  # new file after this much capture time; None = never
    min_free_mb: float = Field(256.0, ge=0)  # refuse to start / stop writing below this free space
    check_period_s: float = Field(1.0, gt=0)  # how often (capture time) size and free space are checked
    # Retention: None keeps every file. A size deletes the series' oldest files (recording.rrd,
    # recording.NNN.rrd in the folder, by index, never the one being written) whenever a new file
    # starts and they are larger together, and also makes room on a full disk before the sink pauses
    # (never the newest finished file, and only where that makes the room). Every file of that name
    # pattern in the folder counts as the series: give the recorder a folder of its own.
    keep_mb: float | None = Field(None, gt=0)

    @model_validator(mode="after")
    def _keep_holds_a_file(self) -> FileSinkConfig:
        # a file rotates once it is past rotate_mb: the finished one and the new one must fit together
        if self.keep_mb is not None and self.rotate_mb is not None and self.keep_mb < 2 * self.rotate_mb:
            raise ValueError(
                f"keep_mb ({self.keep_mb:g}) must be at least 2 x rotate_mb ({self.rotate_mb:g}): the file "
                "that just rotated and the new one are kept together"
            )
        return self


class GrpcSinkConfig(StrictModel):
    """Live viewer over gRPC, loopback only.

    `connect`: stream to a viewer or proxy already listening at `url`.
    `serve`: start `rerun --serve-grpc --bind 127.0.0.1 --port PORT` as a child and stream to it
    (rerun-sdk 0.31.4's own serve_grpc binds 0.0.0.0, which this project does not allow).
    """

    mode: str = Field("connect", pattern=r"^(connect|serve)$")
    url: str = "rerun+http://127.0.0.1:9876/proxy"
    memory_limit: str = "512MiB"  # of the served proxy

    @field_validator("url")
    @classmethod
    def _loopback_only(cls, url: str) -> str:
        host = urlparse(url).hostname
        if host not in LOOPBACK_HOSTS:
            raise ValueError(f"live viewer url must be on 127.0.0.1, got host {host!r}")
        return url

    @property
    def port(self) -> int:
        return urlparse(self.url).port or 9876


class DecimationConfig(StrictModel):
    """Every Nth message per stream name of the stream table (1 = every one), and spatial strides."""

    every_nth: dict[str, int] = {
        "scan": 5,
        "frame": 5,
        "segmentation": 2,
        "sim_truth": 5,
        "safety_command": 5,
        "vehicle_state": 5,
        "sim_pose": 5,
        "health": 1,
    }
    points_every_nth: int = Field(4, ge=1)  # of a segmentation's points
    image_columns_every_nth: int = Field(1, ge=1)  # of each H x W image

    @field_validator("every_nth")
    @classmethod
    def _positive(cls, v: dict[str, int]) -> dict[str, int]:
        bad = {k: n for k, n in v.items() if n < 1}
        if bad:
            raise ValueError(f"decimation factors must be >= 1: {bad}")
        return v


class PriorityConfig(StrictModel):
    """CPU priority of the recorder's own work (priority.py): lowest by default, so that on a loaded
    machine the recorder, not the pipeline, waits (its rings drop what it cannot take, counted)."""

    policy: Literal["nice", "idle", "normal"] = "nice"
    nice: int = Field(19, ge=0, le=19)


class BatcherConfig(StrictModel):
    """rerun's chunk batcher (rr.ChunkBatcherConfig) and periodic flushes of the recording stream.

    What rerun-sdk 0.31.4 holds per open .rrd file:
    - one footer index row per chunk written (~2.5-3.5 kB a chunk with this recorder's timelines and
      components), until the file is closed. rerun cuts a chunk per entity per flush tick: its default
      200 ms cuts ~80 chunks/s, ~100 MB per 40,000 chunks; 2 s cuts ~10x fewer.
    - the pages its threads freed: its allocator (mimalloc 3.1.5) keeps them while rerun's batcher and
      file writer stay busy. A flush every `flush_every_s` and the purge delay
      services/recorder/__init__.py sets (0) give them back; either one alone does not. At the demo's
      2 x 2.5 Hz the RSS levels off after the warm-up; at 2 x 10 Hz on a saturated box it grows ~0.12 MB
      per MB written (+65 MB over a 512 MB file), all of it given back when the file rotates
      (bench/soak.py): the file sink's rotate_mb / rotate_s bounds it.
    A live viewer sees data up to a tick later; a flush blocks the recorder's loop for a few ms.
    """

    flush_tick_s: float = Field(2.0, gt=0)
    flush_num_bytes: int = Field(1 << 20, gt=0)  # rerun's default: a chunk per MiB of one entity
    flush_every_s: float | None = Field(10.0, gt=0)  # None: only when a file is closed

    def rerun(self):
        from datetime import timedelta

        import rerun as rr

        return rr.ChunkBatcherConfig(
            flush_tick=timedelta(seconds=self.flush_tick_s), flush_num_bytes=self.flush_num_bytes
        )


class TruckGeometry(StrictModel):
    """Where the displayed fields start (vehicle frame: origin rear axle centre, x forward)."""

    front_x_m: float = 2.3
    rear_x_m: float = -0.6
    wheelbase_m: float = Field(1.6, gt=0)
    width_m: float = Field(1.2, gt=0)  # of the outline drawn in the 3D view


class RecorderConfig(ServiceSettings):
    keys: list[str] | None = None  # None = every stream the table marks as recorded, for this vehicle
    ring_depth: int = Field(8, ge=1)  # per given key; default keys use the table's depth (16 for control)
    sensors: list[str] = ["front", "rear_down"]  # for the viewer layout and the metadata queries
    file: FileSinkConfig | None = FileSinkConfig()
    grpc: GrpcSinkConfig | None = None
    decimation: DecimationConfig = DecimationConfig()
    priority: PriorityConfig = PriorityConfig()
    batcher: BatcherConfig = BatcherConfig()
    truck: TruckGeometry = TruckGeometry()
    # the one file of sensor -> vehicle poses; those of `sensors` are logged once as static transforms
    mounts_file: Path | None = DEFAULT_MOUNTS_FILE  # relative: from the repo root; None: no transforms
    application_id: str = "forksense"
    recording_id: str | None = None  # None = a fresh one per run; a shared id lets `rerun rrd merge` join
    _extrinsics: dict[str, np.ndarray] = PrivateAttr(default_factory=dict)

    @model_validator(mode="after")
    def _some_sink(self) -> RecorderConfig:
        if self.file is None and self.grpc is None:
            raise ValueError("no sink: set file, grpc or both")
        if self.mounts_file is not None:  # MountsError (a ValueError) names the file and the sensor
            self._extrinsics = {s: mount_of(s, self.mounts_file).transform() for s in self.sensors}
        return self

    @property
    def extrinsics(self) -> dict[str, np.ndarray]:
        """sensor id -> 4 x 4 sensor-to-vehicle pose of each of `sensors`, from the mounts file."""
        return dict(self._extrinsics)
