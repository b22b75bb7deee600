"""Offline segmentation of a recording (`forksense segment`): the live pipeline's steps, frame by frame.

Every complete frame of every sensor: preprocess (the sensor's mount from the mounts file, normals as the
model card says), pack, the model, the labels and confidence masked to valid returns. Each becomes
`OUT/<sensor>_<NNNNNN>.npz` (NNNNNN: the frame's index among that sensor's frames) with the arrays
`forksense preprocess` writes (x, y, z, range, reflectivity, nx, ny, nz, valid; H x W, vehicle frame)
plus `labels` (uint8 class ids) and `confidence` (float32); `OUT/segment.json` says what was done.
Everything that would stop it (unreadable recording, a sensor without a mount, a mode the model does not
take, a bad model) is a SegmentError of one line before the first frame. No Zenoh.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from forksense.contracts.modelcard import InputSpec
from forksense.lidar.preprocessing import Preprocessed, pack, preprocess_ranges


class SegmentError(ValueError):
    """The recording cannot be segmented (one line naming the file and the reason)."""


@dataclass
class SegmentResult:
    out: Path
    frames: dict[str, int] = field(default_factory=dict)
    incomplete: int = 0
    label_counts: dict[str, dict[int, int]] = field(default_factory=dict)


@dataclass(frozen=True)
class SensorSetup:
    name: str
    serial: str
    rows: int
    columns: int
    fps: int
    extrinsics: np.ndarray
    geometry: object  # SensorGeometry


def open_model(model: Path | None, threads: int = 0):
    """The inference runtime (CUDA where this build has it, else the CPU; the shipped model by default);
    SegmentError if it cannot run."""
    import onnxruntime as ort

    from services.inference.config import RuntimeConfig, SessionTuning
    from services.inference.runtime import InferenceRuntime, ModelError

    gpu = "CUDAExecutionProvider" in ort.get_available_providers()
    cfg = RuntimeConfig(
        model_path=model,
        providers=("CUDAExecutionProvider", "CPUExecutionProvider") if gpu else ("CPUExecutionProvider",),
        tuning=SessionTuning(intra_op_threads=threads),
        warmup_runs=0,
    )
    try:
        return InferenceRuntime(cfg, None)
    except ModelError as exc:
        raise SegmentError(str(exc)) from None


def sensor_setups(rec, mounts_file: Path, spec: InputSpec) -> list[SensorSetup]:
    """Each sensor's mount and geometry; SegmentError for a missing mount or a mode the model cannot take."""
    from forksense.lidar import ouster_io
    from forksense.lidar.geometry import SensorGeometry
    from forksense.lidar.mounts import MountsError, mount_of

    setups = []
    for name, meta in zip(rec.sensor_names, rec.metadata_json, strict=True):
        s = ouster_io.metadata_summary(meta)
        problem = spec.shape_mismatch(s["rows"], s["columns"], f"{rec.path}: sensor {name}")
        if problem:
            raise SegmentError(problem)
        try:
            T = mount_of(name, mounts_file).transform()
        except MountsError as exc:
            raise SegmentError(
                f"{exc}; name the sensors with --sensor or write mounts with forksense calibrate"
            ) from None
        geo = SensorGeometry.from_metadata(meta, T)
        setups.append(SensorSetup(name, s["serial"], s["rows"], s["columns"], s["fps"], T, geo))
    return setups


def segment_frame(runtime, p: Preprocessed, spec: InputSpec) -> tuple[np.ndarray, np.ndarray]:
    """labels (uint8 H x W) and confidence (float32 H x W) of one preprocessed scan, 0 where no return."""
    x = pack(p, spec)[None]
    labels, confidence = runtime.run(x)
    valid = p.valid.astype(np.uint8)
    return labels[0] * valid, confidence[0].astype(np.float32) * valid


def segment_recording(
    path: Path,
    out: Path,
    mounts_file: Path,
    model: Path | None = None,
    names: list[str] | None = None,
    meta: str | None = None,
    on_frame: Callable[[str, int, Preprocessed, np.ndarray, np.ndarray, int], None] | None = None,
    progress: Callable[[], None] = lambda: None,
) -> SegmentResult:
    """Segment every complete frame; `on_frame(sensor, index, p, labels, confidence, stamp_ns)` per frame."""
    from forksense.lidar import ouster_io
    from forksense.lidar.preprocessing import normals_settings

    runtime = open_model(model)
    spec = runtime.info.card.input
    normals = normals_settings(spec)
    result = SegmentResult(out)
    try:
        rec = ouster_io.open_recording(path, meta=meta, sensor_names=names)
    except ouster_io.RecordingError as exc:
        raise SegmentError(str(exc)) from None
    with rec:
        setups = sensor_setups(rec, mounts_file, spec)
        out.mkdir(parents=True, exist_ok=True)
        try:
            for index, scan in rec:
                setup = setups[index]
                p = preprocess_ranges(scan.range_mm, scan.reflectivity, setup.geometry, **normals)
                labels, confidence = segment_frame(runtime, p, spec)
                k = result.frames.get(setup.name, 0)
                np.savez_compressed(
                    out / f"{setup.name}_{k:06d}.npz", **p.as_npz_dict(), labels=labels, confidence=confidence
                )
                counts = result.label_counts.setdefault(setup.name, {})
                for cls, n in zip(*np.unique(labels[p.valid], return_counts=True), strict=True):
                    counts[int(cls)] = counts.get(int(cls), 0) + int(n)
                result.frames[setup.name] = k + 1
                if on_frame is not None:
                    on_frame(setup.name, k, p, labels, confidence, scan.stamp_ns)
                progress()
        except ouster_io.RecordingError as exc:
            raise SegmentError(str(exc)) from None
        result.incomplete = rec.incomplete_frames
    write_summary(result, path, runtime, setups, mounts_file)
    return result


def write_summary(
    result: SegmentResult, path: Path, runtime, setups: list[SensorSetup], mounts: Path
) -> None:
    from forksense.contracts.classes import CLASSES

    names = {c.id: c.name for c in CLASSES}
    doc = {
        "source": str(path),
        "model": str(runtime.info.path),
        "model_sha256": runtime.info.sha256,
        "mounts_file": str(mounts),
        "frames": result.frames,
        "incomplete_frames": result.incomplete,
        "sensors": {
            s.name: {
                "serial": s.serial,
                "mode": f"{s.rows}x{s.columns}@{s.fps}",
                "extrinsics": [[float(v) for v in row] for row in s.extrinsics],
            }
            for s in setups
        },
        "arrays": ["x", "y", "z", "range", "reflectivity", "nx", "ny", "nz", "valid", "labels", "confidence"],
        "frame": "vehicle (ISO 8855), destaggered",
        "labelled_points": {
            sensor: {names.get(k, str(k)): v for k, v in sorted(counts.items())}
            for sensor, counts in result.label_counts.items()
        },
    }
    (result.out / "segment.json").write_text(json.dumps(doc, indent=2) + "\n")
