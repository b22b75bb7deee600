"""A nominal Ouster OS0-128 built from datasheet figures, its metadata JSON, rays and the truck pose.

Mounting poses (sensor -> vehicle) are forksense.lidar.geometry.mount_transform, shared with
preprocessing, so the simulator and the pipeline use one convention.

The beam table follows an OS0-128's (docs/external.md, ouster-sdk): about +45.75 to -46.26 deg
elevation with uneven spacing, beam azimuth offsets of about +-11 deg in groups of four (hence
pixel_shift_by_row), 27.1 mm from lidar origin to beam origin, lidar-to-sensor transform
diag(-1, -1, 1) with 36.18 mm in z. The JSON it writes is parsed by `ouster.sdk.core.SensorInfo`; a real
metadata JSON can be used instead.

Rays come from `XYZLut` itself (xyz = direction * range + offset), in the staggered layout, so a RANGE
image holding the cast distance in mm reproduces the hit points exactly through the SDK.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

NOMINAL_TOP_DEG = 45.75
NOMINAL_BOTTOM_DEG = -46.26
BEAM_ORIGIN_MM = 27.116
LIDAR_Z_MM = 36.18


def _nominal_beams(rows: int) -> tuple[list[float], list[float]]:
    """Elevation and azimuth offsets of a 128-beam OS0, subsampled to `rows` beams."""
    i = np.arange(128)
    base = np.linspace(NOMINAL_TOP_DEG, NOMINAL_BOTTOM_DEG, 128)
    # The real spacing alternates within each group of four beams (about 0.6 to 0.9 deg).
    wobble = np.array([0.0, 0.09, -0.05, 0.04])[i % 4]
    wobble[0] = wobble[-1] = 0.0
    alt = base + wobble
    # Four columns of emitters: azimuth offsets +a, +a/3, -a/3, -a; a grows towards the FOV edges.
    a = 8.4 + 2.5 * (np.abs(base) / 46.0) ** 2
    az = a * np.array([1.0, 1.0 / 3.0, -1.0 / 3.0, -1.0])[i % 4]
    step = 128 // rows
    return [round(float(v), 3) for v in alt[::step]], [round(float(v), 3) for v in az[::step]]


def nominal_metadata(
    columns: int = 2048, rows: int = 128, fps: int = 10, serial: str = "992400000001"
) -> str:
    """Ouster metadata JSON of a nominal OS0 (rows 128, or 64/32 beams subsampled for fast tests)."""
    if columns not in (512, 1024, 2048) or rows not in (32, 64, 128):
        raise ValueError(f"unsupported OS0 resolution {rows}x{columns}")
    alt, az = _nominal_beams(rows)
    shift = [int(round(a * columns / 360.0)) for a in az]
    doc = {
        "beam_intrinsics": {
            "beam_altitude_angles": alt,
            "beam_azimuth_angles": az,
            "beam_to_lidar_transform": [1, 0, 0, BEAM_ORIGIN_MM, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1],
            "lidar_origin_to_beam_origin_mm": BEAM_ORIGIN_MM,
        },
        "config_params": {
            "lidar_mode": f"{columns}x{fps}",
            "udp_profile_lidar": "RNG19_RFL8_SIG16_NIR16",
            "min_range_threshold_cm": 50,
            "azimuth_window": [0, 360000],
        },
        "lidar_data_format": {
            "column_window": [0, columns - 1],
            "columns_per_frame": columns,
            "columns_per_packet": 16,
            "pixel_shift_by_row": shift,
            "pixels_per_column": rows,
            "udp_profile_lidar": "RNG19_RFL8_SIG16_NIR16",
            "fps": fps,
        },
        "lidar_intrinsics": {
            "lidar_to_sensor_transform": [-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, LIDAR_Z_MM, 0, 0, 0, 1]
        },
        "imu_intrinsics": {
            "imu_to_sensor_transform": [1, 0, 0, 6.253, 0, 1, 0, -11.775, 0, 0, 1, 7.645, 0, 0, 0, 1]
        },
        "imu_data_format": {"imu_measurements_per_packet": 8, "imu_packets_per_frame": 8},
        "sensor_info": {
            "prod_line": f"OS-0-{rows}",
            "prod_pn": "840-104681-SIM",
            "prod_sn": serial,
            "image_rev": "ousteros-image-prod-bootes-v3.2.0",
            "build_rev": "forksense-sim",
            "initialization_id": 7000001,
            "status": "RUNNING",
        },
        "calibration_status": {"reflectivity": {"valid": True}},
    }
    return json.dumps(doc, indent=1)


def load_metadata(path: str | Path | None, columns: int = 2048, rows: int = 128) -> str:
    """A real metadata JSON from `path`, or the nominal OS0 when path is None."""
    if path is None:
        return nominal_metadata(columns, rows)
    return Path(path).read_text()


@dataclass(frozen=True)
class SensorRays:
    """Per-pixel rays of one sensor in its own frame, staggered layout, flattened row-major (H*W)."""

    metadata_json: str
    h: int
    w: int
    origin_m: np.ndarray  # (H*W, 3) float64, the beam origin (XYZLut offset)
    direction: np.ndarray  # (H*W, 3) float64, unit
    pixel_shift_by_row: tuple[int, ...]

    def in_frame(self, transform: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Origins and directions moved by a 4x4 transform (sensor -> target frame)."""
        rot, trans = transform[:3, :3], transform[:3, 3]
        return self.origin_m @ rot.T + trans, self.direction @ rot.T


def sensor_rays(metadata_json: str) -> SensorRays:
    """Rays exactly as XYZLut defines them: evaluated at 1 m and 2 m to get direction and offset."""
    from ouster.sdk import core

    info = core.SensorInfo(metadata_json)
    lut = core.XYZLut(info)
    h, w = info.h, info.w
    at1 = lut(np.full((h, w), 1000, np.uint32)).reshape(-1, 3)
    at2 = lut(np.full((h, w), 2000, np.uint32)).reshape(-1, 3)
    direction = at2 - at1  # metres per 1000 mm: a unit vector
    origin = at1 - direction
    shift = tuple(int(s) for s in info.format.pixel_shift_by_row)
    return SensorRays(metadata_json, h, w, origin, direction, shift)


def pose2d_transform(x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
    """4x4 vehicle -> yard transform of a truck pose on flat ground."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    out[:2, 3] = (x_m, y_m)
    return out
