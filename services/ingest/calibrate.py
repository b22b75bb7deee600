"""`forksense calibrate RECORDING --out MOUNTS.yaml`: each sensor's mount from the ground it sees.

For every sensor of the recording, the points of its first `frames` complete frames (sensor frame, the
same ray model preprocess uses) go into one robust ground-plane fit (forksense/lidar/calibration.py):
roll, pitch and height. Yaw and x/y cannot be seen from the ground: they come from an existing mounts
file (`--mounts`, the sensor's entry) or the command line (`--yaw`, `--x`, `--y`, which win). The
written file holds every mount of the existing file plus the calibrated ones, so `--mounts OUT` works
for demo, preprocess and segment as it is. Reads files only; no Zenoh.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from forksense.lidar.calibration import GroundFit, fit_ground, mount_from_ground
from forksense.lidar.mounts import Mount, load_mounts


@dataclass(frozen=True)
class SensorCalibration:
    sensor: str
    serial: str
    frames: int
    fit: GroundFit
    mount: Mount

    def line(self) -> str:
        f, m = self.fit, self.mount
        return (
            f"{self.sensor} (sn {self.serial}): roll {m.rpy_deg[0]:.2f} deg, pitch {m.rpy_deg[1]:.2f} deg, "
            f"height {f.height_m:.3f} m (ground normal {f.tilt_deg:.1f} deg from the sensor's z axis); "
            f"yaw {m.rpy_deg[2]:.1f} deg, x {m.xyz_m[0]:.2f} m, y {m.xyz_m[1]:.2f} m kept; "
            f"residual {100 * f.residual_m:.1f} cm RMS over {f.inliers} ground points "
            f"({f.inliers / f.points:.0%} of {f.points} returns, {self.frames} frames)"
        )


def sensor_points(path: Path, frames: int, meta: str | None, names: list[str] | None):
    """{sensor index: (name, serial, [N x 3 sensor-frame points per frame])} of the first frames."""
    from forksense.lidar import ouster_io
    from forksense.lidar.geometry import SensorGeometry
    from forksense.lidar.preprocessing import preprocess_ranges

    out: dict[int, tuple[str, str, list[np.ndarray]]] = {}
    with ouster_io.open_recording(path, meta=meta, sensor_names=names) as rec:
        geos = [SensorGeometry.from_metadata(m, np.eye(4)) for m in rec.metadata_json]
        serials = [str(i.sn) for i in rec.sensor_info]
        for index, scan in rec:
            entry = out.setdefault(index, (rec.sensor_names[index], serials[index], []))
            if len(entry[2]) >= frames:
                if all(len(e[2]) >= frames for e in out.values()) and len(out) == len(geos):
                    break
                continue
            p = preprocess_ranges(scan.range_mm, scan.reflectivity, geos[index])
            entry[2].append(np.stack([p.x[p.valid], p.y[p.valid], p.z[p.valid]], axis=1))
    return out


def calibrate(
    path: Path,
    frames: int = 10,
    mounts: Path | None = None,
    names: list[str] | None = None,
    yaw_deg: float | None = None,
    x_m: float | None = None,
    y_m: float | None = None,
    meta: str | None = None,
) -> tuple[list[SensorCalibration], dict[str, Mount]]:
    """The calibration of each sensor, and the mounts to write (the existing ones plus these)."""
    existing = load_mounts(mounts) if mounts else {}
    result = []
    for _, (name, serial, clouds) in sorted(sensor_points(path, frames, meta, names).items()):
        fit = fit_ground(np.concatenate(clouds))
        old = existing.get(name, Mount())
        yaw = old.rpy_deg[2] if yaw_deg is None else yaw_deg
        x = old.xyz_m[0] if x_m is None else x_m
        y = old.xyz_m[1] if y_m is None else y_m
        result.append(SensorCalibration(name, serial, len(clouds), fit, mount_from_ground(fit, yaw, x, y)))
    return result, {**existing, **{c.sensor: c.mount for c in result}}


def write_mounts(
    out: Path, mounts: dict[str, Mount], calibrations: list[SensorCalibration], source: Path
) -> None:
    doc = {
        "mounts": {
            name: {"xyz_m": [round(v, 4) for v in m.xyz_m], "rpy_deg": [round(v, 3) for v in m.rpy_deg]}
            if m.matrix is None
            else {"matrix": [list(r) for r in m.matrix]}
            for name, m in mounts.items()
        }
    }
    header = [f"# Sensor mounts; roll, pitch and height of these sensors fitted to the ground of {source}:"]
    header += [f"#   {c.line()}" for c in calibrations]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(header) + "\n" + yaml.safe_dump(doc, sort_keys=False))
