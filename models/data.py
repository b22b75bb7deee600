"""Training data: SemanticKITTI-layout folders through the service's own preprocessing, cached on disk.

Each frame is read with `forksense.lidar.kitti.KittiDataset`, preprocessed once with
`forksense.lidar.preprocessing.preprocess_points` (the function the preprocess service runs, so
training and inference cannot drift apart) and cached as one float32 `.npy` of the `forksense preprocess`
planes (x, y, z, range, reflectivity, nx, ny, nz, valid) plus a uint8 label image. An epoch then only
memory-maps the cache, augments the `Preprocessed` planes (models/augment.py) and packs them with
`preprocessing.pack` under the model's InputSpec. Both sensors' frames sit in one list, so batches mix
them at random (the paper's "treat each of the two sensors separately by randomly mixing").
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forksense.contracts.modelcard import InputSpec
from forksense.lidar.kitti import KittiDataset, KittiFormatError
from forksense.lidar.preprocessing import (
    NPZ_ARRAYS,
    Preprocessed,
    PreprocessError,
    input_stats,
    normals_settings,
    pack,
    preprocess_points,
)
from models.augment import AugmentConfig, augment, azimuth_direction
from models.randomise import RandomiseConfig, randomise

CACHE_VERSION = 1


class DataError(ValueError):
    """A dataset or cache problem; the message is one line naming the file."""


@dataclass(frozen=True)
class CachedFrame:
    planes_path: Path  # (9, H, W) float32 in NPZ_ARRAYS order
    labels_path: Path  # (H, W) uint8 class ids
    sequence: int
    index: int
    sensor: str
    direction: float  # +1 / -1: how azimuth changes with the column index (for the roll augmentation)


def open_kitti(root: str | Path, split: str | None) -> KittiDataset:
    """The dataset, with every layout problem turned into a DataError naming the file."""
    try:
        ds = KittiDataset(root, split=split, require_labels=True)
    except KittiFormatError as exc:
        raise DataError(str(exc)) from None
    if len(ds) == 0:
        raise DataError(f"{Path(root)}: split {split!r} has no frames")
    return ds


def _cache_key(ds: KittiDataset, spec: InputSpec, picked: list[int]) -> dict:
    files = [
        [str(f.bin_path), f.bin_path.stat().st_mtime_ns, f.points] for f in (ds.frames[i] for i in picked)
    ]
    root = str(ds.root.resolve())
    return {"version": CACHE_VERSION, "root": root, "normals": normals_settings(spec), "files": files}


def build_cache(
    root: str | Path,
    split: str | None,
    cache_dir: str | Path,
    spec: InputSpec,
    max_frames: int | None = None,
) -> list[CachedFrame]:
    """Preprocess every frame of a split once; reuse the cache when the dataset has not changed.

    Only the spec's normals settings matter here (mean/std are applied later, by `pack`). With
    `max_frames`, only every k-th frame (k = ceil(n / max_frames)) is preprocessed and returned: a
    validation split of hundreds of scans then costs the few it is scored on.
    """
    ds = open_kitti(root, split)
    out = Path(cache_dir) / f"{split or 'all'}_{spec.normals}"
    manifest = out / "manifest.json"
    picked = list(range(0, len(ds), max(1, math.ceil(len(ds) / max_frames)) if max_frames else 1))
    key = _cache_key(ds, spec, picked)
    if manifest.exists():
        try:
            doc = json.loads(manifest.read_text())
            if doc.get("key") == key:
                return [_entry_from_json(e) for e in doc["frames"]]
        except (OSError, ValueError, KeyError, TypeError):
            pass  # an unreadable manifest is rebuilt, not trusted
    out.mkdir(parents=True, exist_ok=True)
    entries = [_cache_frame(ds, i, out, spec) for i in picked]
    doc = {"key": key, "frames": [_entry_to_json(e) for e in entries]}
    manifest.write_text(json.dumps(doc))
    return entries


def _cache_frame(ds: KittiDataset, i: int, out: Path, spec: InputSpec) -> CachedFrame:
    frame = ds.read(i)
    try:
        p = preprocess_points(frame.xyz_m, frame.reflectivity, frame.extrinsics, **normals_settings(spec))
    except PreprocessError as exc:
        raise DataError(f"{ds.frames[i].bin_path}: {exc}") from None
    stem = f"{frame.sequence:02d}_{frame.index:06d}"
    planes = np.stack([np.asarray(getattr(p, n), np.float32) for n in NPZ_ARRAYS])
    np.save(out / f"{stem}.npy", planes)
    np.save(out / f"{stem}_labels.npy", frame.labels.astype(np.uint8))
    return CachedFrame(
        out / f"{stem}.npy",
        out / f"{stem}_labels.npy",
        frame.sequence,
        frame.index,
        frame.sensor,
        azimuth_direction(p),
    )


def _entry_to_json(e: CachedFrame) -> dict:
    return {**e.__dict__, "planes_path": str(e.planes_path), "labels_path": str(e.labels_path)}


def _entry_from_json(d: dict) -> CachedFrame:
    return CachedFrame(**{**d, "planes_path": Path(d["planes_path"]), "labels_path": Path(d["labels_path"])})


def load_cached(entry: CachedFrame) -> tuple[Preprocessed, np.ndarray]:
    """The cached Preprocessed (memory-mapped planes) and its label image."""
    try:
        planes = np.load(entry.planes_path, mmap_mode="r")
        labels = np.load(entry.labels_path)
    except (OSError, ValueError) as exc:
        raise DataError(
            f"{entry.planes_path}: unreadable cache file ({exc}); delete the cache folder"
        ) from None
    return Preprocessed.from_npz_dict(dict(zip(NPZ_ARRAYS, planes, strict=True))), labels


def stats_for(entries: list[CachedFrame], spec: InputSpec, max_frames: int, seed: int = 0) -> InputSpec:
    """The spec with mean/std computed (input_stats) over up to max_frames training frames."""
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(entries), size=min(max_frames, len(entries)), replace=False)
    items = (load_cached(entries[i])[0] for i in sorted(pick))
    mean, std = input_stats(items, spec.channels, spec.reflectivity_scale)
    return spec.model_copy(update={"mean": mean, "std": std})


def frames_with(entries: list[CachedFrame], class_id: int) -> np.ndarray:
    """Bool per frame: does its label image hold class_id (read from the cached label files)."""
    return np.array([bool((np.load(e.labels_path) == class_id).any()) for e in entries])


class SegmentationDataset:
    """torch-style dataset of (input (C, H, w) float32, labels (H, w) int64) pairs.

    With `augment_cfg` it draws a random roll, flip and azimuth crop per item (training); without it
    it returns the whole scan (validation). `seed` plus the item index seed each draw, so a run
    with the same seed and epoch sees the same crops.
    """

    def __init__(
        self,
        entries: list[CachedFrame],
        spec: InputSpec,
        augment_cfg: AugmentConfig | None = None,
        seed: int = 0,
        randomise_cfg: RandomiseConfig | None = None,
    ):
        self.entries = entries
        self.spec = spec
        self.augment_cfg = augment_cfg
        self.randomise_cfg = randomise_cfg
        self.seed = seed
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.entries)

    def __getitem__(self, i: int):
        import torch

        entry = self.entries[i]
        p, labels = load_cached(entry)
        if self.augment_cfg is not None:
            rng = np.random.default_rng([self.seed, self.epoch, i])
            p, labels = augment(p, labels, self.augment_cfg, rng, entry.direction)
            if self.randomise_cfg is not None:
                p, labels = randomise(p, labels, self.randomise_cfg, rng)
        h, w = p.shape
        spec = self.spec.model_copy(update={"height": h, "width": w})
        x = pack(p, spec)
        return torch.from_numpy(x), torch.from_numpy(labels.astype(np.int64))
