"""What a recording is (`forksense inspect`): sensors, mode, frame count, valid-return fraction.

Works on Ouster pcap (with its JSON) and OSF files and on SemanticKITTI-layout folders. Pure apart from
reading the files; raises RecordingError / KittiFormatError with a one-line message naming the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from forksense.lidar import kitti


def inspect_path(path: str | Path, meta: str | None = None) -> dict:
    """A summary dict: format, frames, incomplete_frames, sensors, valid_return_fraction."""
    path = Path(path)
    if path.is_dir():
        return _inspect_kitti(path)
    return _inspect_recording(path, meta)


def _inspect_recording(path: Path, meta: str | None = None) -> dict:
    from forksense.lidar import ouster_io  # ouster-sdk loads only when a recording is inspected

    with ouster_io.open_recording(path, meta=meta) as rec:
        sensors = [ouster_io.metadata_summary(m) for m in rec.metadata_json]
        frames = [0] * len(sensors)
        valid = total = 0
        for index, scan in rec:
            frames[index] += 1
            valid += int(np.count_nonzero(scan.range_mm))
            total += scan.range_mm.size
        incomplete = rec.incomplete_frames
    for summary, count in zip(sensors, frames, strict=True):
        summary["frames"] = count
    return {
        "path": str(path),
        "format": rec.kind,
        "frames": sum(frames),
        "incomplete_frames": incomplete,
        "sensors": sensors,
        "valid_return_fraction": valid / total if total else 0.0,
    }


def _kitti_sensor(dataset: kitti.KittiDataset, seq: int) -> dict:
    meta = dataset.sequence_meta(seq)
    if meta is None:
        proj = dataset.projection
        return {
            "product": "unknown (point cloud)",
            "serial": "",
            "columns": proj.width,
            "rows": proj.height,
            "fps": None,
            "sensor": "velodyne",
        }
    ouster_meta = meta.get("ouster_metadata") or {}
    fmt = ouster_meta.get("lidar_data_format") or ouster_meta.get("data_format") or {}
    info = ouster_meta.get("sensor_info") or ouster_meta
    return {
        "product": info.get("prod_line", "unknown"),
        "serial": str(info.get("prod_sn", "")),
        "columns": meta["width"],
        "rows": meta["height"],
        "fps": fmt.get("fps"),
        "sensor": meta["sensor"],
    }


def _inspect_kitti(path: Path) -> dict:
    dataset = kitti.KittiDataset(path, require_labels=False)
    sensors: dict[tuple, dict] = {}
    valid = total = 0
    for i in range(len(dataset)):
        ref = dataset.frames[i]
        summary = _kitti_sensor(dataset, ref.sequence)
        entry = sensors.setdefault(tuple(summary.items()), {**summary, "frames": 0})
        entry["frames"] += 1
        frame = dataset.read(i)
        valid += int(np.count_nonzero(np.any(frame.xyz_m != 0, axis=2)))
        total += frame.xyz_m.shape[0] * frame.xyz_m.shape[1]
    return {
        "path": str(path),
        "format": "kitti",
        "frames": len(dataset),
        "incomplete_frames": 0,
        "sensors": list(sensors.values()),
        "valid_return_fraction": valid / total if total else 0.0,
        "sequences": dataset.sequences,
        "label_map": dataset.label_map.name,
    }
