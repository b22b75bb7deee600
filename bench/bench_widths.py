"""Do a model's labels hold at each width? The same real scans at 2048, 1024 and 512 columns.

Each frame of RECORDING (vehicle frame by MOUNTS) is segmented at its own width and again after
resampling (every 2nd / 4th column: what a 1024 / 512 mode of the same sensor sees) and after cropping
(the first half of the columns: same resolution, half the field of view). Agreement = share of valid
pixels whose label equals the full-width run's label at the same place. Points go through
preprocess_points for every variant, so only the width differs.

    forksense calibrate REC.osf --sensor front,rear_down --out M.yaml
    python bench/bench_widths.py REC.osf --mounts M.yaml --sensor front,rear_down
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

from forksense.lidar import ouster_io
from forksense.lidar.geometry import SensorGeometry
from forksense.lidar.mounts import mount_of
from forksense.lidar.preprocessing import preprocess_points, preprocess_ranges
from services.inference.offline import open_model, segment_frame
from services.preprocess.frames import normals_settings


def variants(xyz: np.ndarray, refl: np.ndarray, widths: tuple[int, ...]):
    """(name, column index into the full image, xyz, reflectivity) of each resampled / cropped variant."""
    w = xyz.shape[1]
    cols = np.arange(w)
    yield f"full {w}", cols, xyz, refl
    for target in widths:
        if target < w and w % target == 0:
            step = w // target
            yield f"resampled {target}", cols[::step], xyz[:, ::step], refl[:, ::step]
    half = w // 2
    if half in widths:
        yield f"cropped {half}", cols[:half], xyz[:, :half], refl[:, :half]


def agreement(path: Path, mounts: Path, names: list[str] | None) -> dict[str, list[float]]:
    runtime = open_model(None)
    spec = runtime.info.card.input
    kw = normals_settings(spec)
    out: dict[str, list[float]] = {}
    with ouster_io.open_recording(path, sensor_names=names) as rec:
        geos = [SensorGeometry.from_metadata(m, np.eye(4)) for m in rec.metadata_json]
        for index, scan in rec:
            name = rec.sensor_names[index]
            p = preprocess_ranges(scan.range_mm, scan.reflectivity, geos[index], **kw)  # sensor frame
            xyz = np.stack([p.x, p.y, p.z], axis=2)
            T = mount_of(name, mounts).transform()
            ref = None
            for label, cols, x, r in variants(xyz, p.reflectivity, spec.accepted_widths):
                q = preprocess_points(np.ascontiguousarray(x), np.ascontiguousarray(r), T, **kw)
                labels, _ = segment_frame(runtime, q, spec)
                if ref is None:
                    ref, ref_valid = labels, q.valid
                    continue
                both = q.valid & ref_valid[:, cols]
                agree = float(np.mean(labels[both] == ref[:, cols][both]))
                out.setdefault(f"{name} {label}", []).append(agree)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("path", type=Path)
    ap.add_argument("--mounts", type=Path, required=True)
    ap.add_argument("--sensor")
    args = ap.parse_args()
    names = args.sensor.split(",") if args.sensor else None
    result = agreement(args.path, args.mounts, names)
    for key, values in result.items():
        share = 100 * np.mean(values)
        print(f"{key}: label agreement with the full-width run {share:.1f} % ({len(values)} frames)")
    print(json.dumps({"load": os.getloadavg(), "agreement": result}))


if __name__ == "__main__":
    main()
