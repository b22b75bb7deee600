"""In-memory scan types shared by the readers, the simulator, preprocessing and training.

Pure numpy; no Zenoh, no protobuf. The ingest service converts a RawScan to a LidarScan message.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RawScan:
    """One frame of one sensor, as the sensor delivers it.

    Ouster-style sources fill `range_mm` (staggered unless `destaggered`), point sources such as
    SemanticKITTI folders fill `xyz_m` (H x W x 3, sensor frame, destaggered) instead.
    `labels` are class ids of forksense/contracts/classes.py (already mapped), same layout as the images.
    """

    sensor: str
    frame_counter: int
    stamp_ns: int  # capture time of the first column
    reflectivity: np.ndarray  # uint8 H x W
    column_timestamp_ns: np.ndarray  # uint64 W
    range_mm: np.ndarray | None = None  # uint32 H x W, 0 = no return
    xyz_m: np.ndarray | None = None  # float32 H x W x 3
    signal: np.ndarray | None = None  # uint16 H x W
    column_status: np.ndarray | None = None  # uint32 W
    labels: np.ndarray | None = None  # uint8 H x W
    instances: np.ndarray | None = None  # uint16 H x W
    destaggered: bool = False

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.reflectivity.shape)
