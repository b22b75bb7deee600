"""SemanticKITTI-layout datasets: the writer the simulator and recorder use, the reader training uses.

Layout (docs/external.md, SemanticKITTI): `ROOT/sequences/XX/velodyne/NNNNNN.bin` (float32 N x 4: x, y, z,
remission), `ROOT/sequences/XX/labels/NNNNNN.label` (uint32: semantic id low 16 bits, instance high 16)
and a label map YAML (`labels`, `color_map` BGR, `learning_map`, `learning_map_inv`, `learning_ignore`,
`split`). forksense adds two files that plain SemanticKITTI readers ignore:

- `ROOT/sequences/XX/forksense.json`: height, width, sensor, extrinsics (sensor -> vehicle, ISO 8855),
  run, split and the sensor's Ouster metadata. With it, a scan holds all H*W pixels of the destaggered
  image in row-major order ((0, 0, 0) where there was no return), so the image is recovered exactly.
- `ROOT/dataset.yaml`: the label map of the dataset with its split filled in (see write_dataset_yaml).

Clouds without forksense.json (SemanticKITTI's Velodyne, SemanticTHAB) are unordered; the reader
projects them spherically (the paper's formula) and keeps each point's pixel so that predictions go back
to every point for point-wise evaluation. Pure module: numpy and yaml only.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from forksense.lidar.scan import RawScan

LABEL_MAP_DIR = Path(__file__).parent / "label_maps"
DATASET_YAML = "dataset.yaml"
SEQUENCE_META = "forksense.json"
DEFAULT_EXTRINSICS = np.eye(4)
NOMINAL_PERIOD_NS = 100_000_000  # 10 Hz, used for stamps when a sequence has no times.txt


class KittiFormatError(ValueError):
    """A dataset file is missing or malformed; the message is one line naming the file."""


# ---------------------------------------------------------------------------------------------------------
# Label maps


@dataclass(frozen=True)
class LabelMap:
    """A SemanticKITTI label map whose learning ids are forksense class ids."""

    name: str
    labels: dict[int, str]
    color_map: dict[int, tuple[int, ...]]  # BGR
    learning_map: dict[int, int]  # raw id -> forksense class id
    learning_map_inv: dict[int, int]  # forksense class id -> raw id
    learning_ignore: dict[int, bool]
    split: dict[str, list[int]] = field(default_factory=dict)

    def lut(self) -> tuple[np.ndarray, np.ndarray]:
        """(raw -> class id as uint8, raw id known as bool), both indexed by raw id up to 65535."""
        table = np.zeros(1 << 16, np.uint8)
        known = np.zeros(1 << 16, bool)
        for raw, ours in self.learning_map.items():
            table[raw] = ours
            known[raw] = True
        return table, known

    def to_yaml_dict(self) -> dict[str, Any]:
        return {
            "labels": dict(self.labels),
            "color_map": {k: list(v) for k, v in self.color_map.items()},
            "learning_map": dict(self.learning_map),
            "learning_map_inv": dict(self.learning_map_inv),
            "learning_ignore": dict(self.learning_ignore),
            "split": {k: list(v) for k, v in self.split.items()},
        }


def load_label_map(name_or_path: str | Path) -> LabelMap:
    """A shipped map by name ('forksense', 'semantickitti') or any label map YAML by path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = LABEL_MAP_DIR / f"{name_or_path}.yaml"
    try:
        doc = yaml.safe_load(path.read_text())
        return LabelMap(
            name=str(doc.get("label_map", path.stem)),
            labels={int(k): str(v) for k, v in doc["labels"].items()},
            color_map={int(k): tuple(int(c) for c in v) for k, v in doc.get("color_map", {}).items()},
            learning_map={int(k): int(v) for k, v in doc["learning_map"].items()},
            learning_map_inv={int(k): int(v) for k, v in doc.get("learning_map_inv", {}).items()},
            learning_ignore={int(k): bool(v) for k, v in doc.get("learning_ignore", {}).items()},
            split={str(k): [int(s) for s in (v or [])] for k, v in (doc.get("split") or {}).items()},
        )
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise KittiFormatError(f"{path}: not a readable label map ({type(exc).__name__}: {exc})") from None


# ---------------------------------------------------------------------------------------------------------
# Writing


def sequence_dir(root: str | Path, sequence_id: int) -> Path:
    return Path(root) / "sequences" / f"{int(sequence_id):02d}"


def write_scan(
    root: str | Path,
    sequence_id: int,
    index: int,
    xyz_m: np.ndarray,
    reflectivity: np.ndarray,
    labels: np.ndarray | None,
    instances: np.ndarray | None = None,
) -> Path:
    """Write one destaggered H x W image (sensor frame) as all H*W points in row-major order.

    remission = reflectivity / 255; labels are forksense class ids, written as raw ids of the forksense
    label map (identical); `labels=None` writes no label file (an unlabeled recording).
    Returns the .bin path.
    """
    xyz = np.asarray(xyz_m, np.float32)
    if xyz.ndim != 3 or xyz.shape[2] != 3:
        raise ValueError(f"xyz_m must be H x W x 3, got {xyz.shape}")
    shape = xyz.shape[:2]
    refl = np.asarray(reflectivity)
    if refl.shape != shape:
        raise ValueError(f"reflectivity shape {refl.shape} does not match xyz_m {shape}")
    seq = sequence_dir(root, sequence_id)
    (seq / "velodyne").mkdir(parents=True, exist_ok=True)
    points = np.empty((xyz.shape[0] * xyz.shape[1], 4), np.float32)
    points[:, :3] = xyz.reshape(-1, 3)
    points[:, 3] = refl.reshape(-1).astype(np.float32) / np.float32(255.0)
    bin_path = seq / "velodyne" / f"{int(index):06d}.bin"
    points.tofile(bin_path)
    if labels is not None:
        (seq / "labels").mkdir(exist_ok=True)
        _label_words(labels, instances, shape).tofile(seq / "labels" / f"{int(index):06d}.label")
    return bin_path


def _label_words(labels: np.ndarray, instances: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    sem = np.asarray(labels)
    if sem.shape != shape:
        raise ValueError(f"labels shape {sem.shape} does not match xyz_m {shape}")
    if sem.size and (sem.min() < 0 or sem.max() > 0xFFFF):
        raise ValueError("labels must be class ids in 0..65535")
    words = sem.reshape(-1).astype(np.uint32)
    if instances is not None:
        inst = np.asarray(instances)
        if inst.shape != shape:
            raise ValueError(f"instances shape {inst.shape} does not match xyz_m {shape}")
        words |= (inst.reshape(-1).astype(np.uint32) & 0xFFFF) << 16
    return words


def image_size_from_metadata(metadata_json: str) -> tuple[int, int]:
    """(height, width) from Ouster metadata JSON, current ('lidar_data_format') or legacy format."""
    doc = json.loads(metadata_json)
    fmt = doc.get("lidar_data_format") or doc.get("data_format")
    if not fmt:
        raise KeyError("metadata has neither lidar_data_format nor data_format")
    return int(fmt["pixels_per_column"]), int(fmt["columns_per_frame"])


def write_sequence_meta(
    root: str | Path,
    sequence_id: int,
    sensor: str,
    metadata_json: str,
    extrinsics: np.ndarray,
    run: int,
    split: str,
    height: int | None = None,
    width: int | None = None,
) -> Path:
    """Write `sequences/XX/forksense.json`; height/width default to the metadata's image size."""
    if height is None or width is None:
        height, width = image_size_from_metadata(metadata_json)
    ext = np.asarray(extrinsics, np.float64)
    if ext.shape != (4, 4):
        raise ValueError(f"extrinsics must be 4 x 4, got {ext.shape}")
    meta = {
        "height": int(height),
        "width": int(width),
        "sensor": str(sensor),
        "extrinsics": ext.tolist(),
        "run": int(run),
        "split": str(split),
        "ouster_metadata": json.loads(metadata_json) if metadata_json else None,
    }
    seq = sequence_dir(root, sequence_id)
    seq.mkdir(parents=True, exist_ok=True)
    path = seq / SEQUENCE_META
    path.write_text(json.dumps(meta, indent=1))
    return path


def write_dataset_yaml(
    root: str | Path, split: dict[str, list[int]], label_map: str | Path = "forksense"
) -> Path:
    """Write `ROOT/dataset.yaml`: the label map (full SemanticKITTI format) with this dataset's split."""
    unknown = set(split) - {"train", "valid", "test"}
    if unknown:
        raise ValueError(f"split keys must be train/valid/test, got {sorted(unknown)}")
    lmap = load_label_map(label_map)
    doc = lmap.to_yaml_dict()
    doc["split"] = {k: [int(s) for s in split.get(k, [])] for k in ("train", "valid", "test")}
    doc = {"label_map": lmap.name, **doc}
    path = Path(root) / DATASET_YAML
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


# ---------------------------------------------------------------------------------------------------------
# Reading


@dataclass(frozen=True)
class SphericalProjection:
    """Image size and vertical field of view for unordered clouds (defaults: HDL-64E as in RangeNet++)."""

    height: int = 64
    width: int = 2048
    fov_up_deg: float = 3.0
    fov_down_deg: float = -25.0

    def pixels(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(v, u) per point: u = 1/2 (1 - atan2(y, x) / pi) W, v = (1 - (asin(z / r) + f_down) / f) H."""
        r = np.linalg.norm(xyz, axis=1)
        fov_down = np.radians(self.fov_down_deg)
        fov = np.radians(self.fov_up_deg) - fov_down
        with np.errstate(invalid="ignore", divide="ignore"):
            pitch = np.arcsin(np.where(r > 0, xyz[:, 2] / np.where(r > 0, r, 1.0), 0.0))
        yaw = np.arctan2(xyz[:, 1], xyz[:, 0])
        u = np.floor(0.5 * (1.0 - yaw / np.pi) * self.width)
        v = np.floor((1.0 - (pitch - fov_down) / fov) * self.height)
        u = np.clip(u, 0, self.width - 1).astype(np.int64)
        v = np.clip(v, 0, self.height - 1).astype(np.int64)
        return v, u


@dataclass
class KittiFrame:
    """One scan as an image plus the point -> pixel index for point-wise evaluation."""

    sequence: int
    index: int
    stamp_ns: int
    sensor: str
    extrinsics: np.ndarray  # 4 x 4, sensor -> vehicle
    xyz_m: np.ndarray  # float32 H x W x 3, sensor frame, destaggered; (0, 0, 0) = no return
    reflectivity: np.ndarray  # uint8 H x W
    labels: np.ndarray | None  # uint8 H x W, forksense class ids
    instances: np.ndarray | None  # uint16 H x W
    pixel_index: np.ndarray  # int64 N: flat pixel (v * W + u) of every point of the file
    point_labels: np.ndarray | None  # uint8 N: forksense class id of every point of the file
    ordered: bool  # True: the file is the image itself (pixel_index is the identity)


@dataclass(frozen=True)
class _FrameRef:
    sequence: int
    index: int
    bin_path: Path
    label_path: Path | None
    points: int


def read_sequence_meta(seq_dir: Path) -> dict[str, Any] | None:
    path = seq_dir / SEQUENCE_META
    if not path.exists():
        return None
    try:
        meta: dict[str, Any] = json.loads(path.read_text())
        meta["height"], meta["width"] = int(meta["height"]), int(meta["width"])
        meta["extrinsics"] = np.asarray(meta.get("extrinsics", DEFAULT_EXTRINSICS), np.float64).reshape(4, 4)
        return meta
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise KittiFormatError(f"{path}: unreadable sequence meta ({type(exc).__name__}: {exc})") from None


class KittiDataset:
    """Frames of a SemanticKITTI-layout folder, validated when opened.

    label_map: a map name or YAML path; default `ROOT/dataset.yaml` if present, else 'forksense' when
    the sequences carry forksense.json (written by write_scan), else 'semantickitti'.
    split: None for every sequence present, or 'train' / 'valid' / 'test' from the label map's split.
    require_labels: default True except for the 'test' split.
    """

    def __init__(
        self,
        root: str | Path,
        split: str | None = None,
        label_map: str | Path | LabelMap | None = None,
        projection: SphericalProjection | None = None,
        require_labels: bool | None = None,
        check_label_ids: bool = True,
    ) -> None:
        self.root = Path(root)
        if not (self.root / "sequences").is_dir():
            raise KittiFormatError(f"{self.root}: no sequences/ folder (not a SemanticKITTI-layout dataset)")
        self.label_map = self._resolve_label_map(label_map)
        self._lut, self._known = self.label_map.lut()
        self.projection = projection or SphericalProjection()
        self.require_labels = (split != "test") if require_labels is None else require_labels
        self.sequences = self._sequences(split)
        self.meta: dict[int, dict[str, Any] | None] = {}
        self.frames: list[_FrameRef] = []
        for seq in self.sequences:
            self._scan_sequence(seq, check_label_ids)

    def _resolve_label_map(self, label_map: str | Path | LabelMap | None) -> LabelMap:
        if isinstance(label_map, LabelMap):
            return label_map
        if label_map is not None:
            return load_label_map(label_map)
        own = self.root / DATASET_YAML
        if own.exists():
            return load_label_map(own)
        # write_scan always writes forksense ids, so a folder written by forksense reads as such.
        written_by_us = any((self.root / "sequences").glob(f"*/{SEQUENCE_META}"))
        return load_label_map("forksense" if written_by_us else "semantickitti")

    def _sequences(self, split: str | None) -> list[int]:
        present = sorted(int(p.name) for p in (self.root / "sequences").iterdir() if p.name.isdigit())
        if split is None:
            return present
        if split not in self.label_map.split:
            raise KittiFormatError(f"{self.root}: label map '{self.label_map.name}' has no split '{split}'")
        wanted = self.label_map.split[split]
        missing = [s for s in wanted if s not in present]
        if missing:
            raise KittiFormatError(
                f"{sequence_dir(self.root, missing[0])}: sequence of split '{split}' missing"
            )
        return list(wanted)

    def _scan_sequence(self, seq: int, check_label_ids: bool) -> None:
        seq_dir = sequence_dir(self.root, seq)
        meta = self.meta[seq] = read_sequence_meta(seq_dir)
        for bin_path in sorted((seq_dir / "velodyne").glob("*.bin")):
            size = bin_path.stat().st_size
            if size % 16:
                raise KittiFormatError(
                    f"{bin_path}: size {size} is not a multiple of 16 bytes (N x 4 float32)"
                )
            n = size // 16
            if meta is not None and n != meta["height"] * meta["width"]:
                raise KittiFormatError(
                    f"{bin_path}: {n} points, but {SEQUENCE_META} says a "
                    f"{meta['height']}x{meta['width']} image"
                )
            label_path = seq_dir / "labels" / (bin_path.stem + ".label")
            if not label_path.exists():
                if self.require_labels:
                    raise KittiFormatError(f"{label_path}: label file missing")
                label_path = None  # type: ignore[assignment]  # _FrameRef takes None: no labels
            else:
                self._check_label_file(label_path, n, check_label_ids)
            self.frames.append(_FrameRef(seq, int(bin_path.stem), bin_path, label_path, n))

    def _check_label_file(self, path: Path, n: int, check_ids: bool) -> None:
        size = path.stat().st_size
        if size != 4 * n:
            raise KittiFormatError(f"{path}: {size} bytes, expected {4 * n} (one uint32 per point)")
        if check_ids:
            raw = np.fromfile(path, np.uint32) & 0xFFFF
            bad = ~self._known[raw]  # a table lookup, not a sort: opening stays cheap on big datasets
            if bad.any():
                unknown = np.unique(raw[bad])
                raise KittiFormatError(
                    f"{path}: raw label ids {unknown[:5].tolist()} not in label map '{self.label_map.name}'"
                )

    def __len__(self) -> int:
        return len(self.frames)

    def read(self, i: int) -> KittiFrame:
        ref = self.frames[i]
        points = np.fromfile(ref.bin_path, np.float32).reshape(-1, 4)
        words = np.fromfile(ref.label_path, np.uint32) if ref.label_path is not None else None
        if words is not None and words.size != points.shape[0]:
            raise KittiFormatError(f"{ref.label_path}: changed since the dataset was opened")
        point_labels = None if words is None else self._lut[words & 0xFFFF]
        point_inst = None if words is None else (words >> 16).astype(np.uint16)
        meta = self.meta[ref.sequence]
        if meta is not None:
            h, w = meta["height"], meta["width"]
            pixel_index = np.arange(points.shape[0], dtype=np.int64)
        else:
            h, w = self.projection.height, self.projection.width
            pixel_index = self._project(points)
        image = _scatter(points, point_labels, point_inst, pixel_index, h, w, ordered=meta is not None)
        return KittiFrame(
            sequence=ref.sequence,
            index=ref.index,
            stamp_ns=self._stamp_ns(ref),
            sensor=str(meta["sensor"]) if meta else "velodyne",
            extrinsics=meta["extrinsics"] if meta else DEFAULT_EXTRINSICS.copy(),
            pixel_index=pixel_index,
            point_labels=point_labels,
            ordered=meta is not None,
            **image,
        )

    def _project(self, points: np.ndarray) -> np.ndarray:
        v, u = self.projection.pixels(points[:, :3].astype(np.float64))
        index: np.ndarray = v * self.projection.width + u
        return index

    def _stamp_ns(self, ref: _FrameRef) -> int:
        times = sequence_dir(self.root, ref.sequence) / "times.txt"
        if times.exists():
            lines = times.read_text().split()
            if ref.index < len(lines):
                return int(round(float(lines[ref.index]) * 1e9))
        return ref.index * NOMINAL_PERIOD_NS

    def sequence_meta(self, sequence: int) -> dict[str, Any] | None:
        return self.meta.get(sequence)


def _scatter(
    points: np.ndarray,
    point_labels: np.ndarray | None,
    point_inst: np.ndarray | None,
    pixel_index: np.ndarray,
    h: int,
    w: int,
    ordered: bool,
) -> dict[str, Any]:
    """Images from points; where several points share a pixel the nearest wins (drawn last)."""
    reflectivity_all = np.clip(np.rint(points[:, 3] * 255.0), 0, 255).astype(np.uint8)
    if ordered:  # the file is the image: no scatter needed
        return {
            "xyz_m": np.ascontiguousarray(points[:, :3]).reshape(h, w, 3),
            "reflectivity": reflectivity_all.reshape(h, w),
            "labels": None if point_labels is None else point_labels.reshape(h, w),
            "instances": None if point_inst is None else point_inst.reshape(h, w),
        }
    order = np.argsort(-np.linalg.norm(points[:, :3], axis=1), kind="stable")
    idx = pixel_index[order]
    xyz = np.zeros((h * w, 3), np.float32)
    xyz[idx] = points[order, :3]
    refl = np.zeros(h * w, np.uint8)
    refl[idx] = reflectivity_all[order]
    labels: np.ndarray | None
    instances: np.ndarray | None
    labels = instances = None
    if point_labels is not None:
        labels = np.zeros(h * w, np.uint8)
        labels[idx] = point_labels[order]
        instances = np.zeros(h * w, np.uint16)
        instances[idx] = point_inst[order]  # type: ignore[index]  # given whenever point_labels is
        labels, instances = labels.reshape(h, w), instances.reshape(h, w)
    return {
        "xyz_m": xyz.reshape(h, w, 3),
        "reflectivity": refl.reshape(h, w),
        "labels": labels,
        "instances": instances,
    }


def to_raw_scan(frame: KittiFrame) -> RawScan:
    """The frame as a RawScan (xyz source, destaggered), as the ingest service publishes it."""
    h, w = frame.reflectivity.shape
    return RawScan(
        sensor=frame.sensor,
        frame_counter=frame.index,
        stamp_ns=frame.stamp_ns,
        reflectivity=frame.reflectivity,
        column_timestamp_ns=np.full(w, frame.stamp_ns, np.uint64),
        xyz_m=frame.xyz_m,
        labels=frame.labels,
        instances=frame.instances,
        destaggered=True,
    )
