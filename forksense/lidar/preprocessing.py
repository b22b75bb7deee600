"""Preprocessing facade: a scan (range image or point image) to the model's input channels.

Steps (paper, "Preprocessing"): destagger, points from the sensor's own ray lookup, into the ISO 8855
vehicle frame, Euclidean range, surface normals; then `pack` lays the channels out as the model card's
InputSpec says. The same functions build training inputs (models/) and live Frames (services/preprocess),
so training and inference cannot drift apart.

Conventions (all arrays H x W, destaggered, float32 unless said):
- `range` is the Euclidean distance of the point from the sensor frame's origin (m), computed the same
  way for Ouster range images and for point images (SemanticKITTI layout), 0 at no return.
- `reflectivity` is the calibrated 0-255 value as float32 (not scaled here; `pack` scales).
- Every array is exactly 0 where `valid` is False; `nx, ny, nz` are 0 where the pixel has no normal
  (`normal_valid` False) even if the pixel itself is valid.
- No NaN or inf ever leaves: non-finite inputs are masked and counted in `invalid_returns`.

numpy + the compiled kernels of kernels.py (numba); no Zenoh, no protobuf.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from forksense.contracts.modelcard import DEFAULT_CHANNELS, InputSpec
from forksense.lidar import kernels
from forksense.lidar.geometry import (
    PreprocessError,
    SensorGeometry,
    check_extrinsics,
)
from forksense.lidar.normals import MAX_JUMP_M, METHODS, REL_JUMP, normals_planar

__all__ = [
    "NPZ_ARRAYS",
    "PreprocessError",
    "Preprocessed",
    "input_stats",
    "normals_settings",
    "pack",
    "preprocess_points",
    "preprocess_ranges",
]

NPZ_ARRAYS = ("x", "y", "z", "range", "reflectivity", "nx", "ny", "nz", "valid")  # `forksense preprocess`


@dataclass(eq=False)
class Preprocessed:
    """One preprocessed scan of one sensor (see the module docstring for the conventions)."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    range: np.ndarray
    reflectivity: np.ndarray
    nx: np.ndarray
    ny: np.ndarray
    nz: np.ndarray
    valid: np.ndarray
    invalid_returns: int = 0
    normal_valid: np.ndarray | None = field(default=None, repr=False)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.valid.shape)

    @property
    def valid_count(self) -> int:
        return int(np.count_nonzero(self.valid))

    def xyz_chw(self) -> np.ndarray:
        """Vehicle-frame points as one (3, H, W) float32 array (the Frame's xyz_m)."""
        base = self.x.base
        if base is not None and base.ndim == 3 and base.shape[1:] == self.shape and self.y.base is base:
            xyz = base[:3]
            planes = zip(xyz, (self.x, self.y, self.z), strict=True)
            same = (a.ctypes.data == b.ctypes.data for a, b in planes)
            if all(same) and self.x.strides == xyz[0].strides:
                return xyz  # x, y, z are the first planes of one block: no copy
        return np.stack([self.x, self.y, self.z])

    def as_npz_dict(self) -> dict[str, np.ndarray]:
        """Exactly the arrays of the `forksense preprocess` contract, for np.savez."""
        return {name: getattr(self, name) for name in NPZ_ARRAYS}

    @classmethod
    def from_npz_dict(cls, arrays: Mapping[str, npt.ArrayLike]) -> Preprocessed:
        """Back from `as_npz_dict` (or an opened .npz file)."""
        missing = [n for n in NPZ_ARRAYS if n not in arrays]
        if missing:
            raise PreprocessError(f"preprocessed arrays missing: {missing}")
        kw: dict[str, Any] = {
            n: np.asarray(arrays[n], dtype=bool if n == "valid" else np.float32) for n in NPZ_ARRAYS
        }
        nv = (kw["nx"] != 0) | (kw["ny"] != 0) | (kw["nz"] != 0)
        return cls(**kw, normal_valid=nv)


def _check_image(name: str, img: np.ndarray, shape: tuple[int, int]) -> None:
    if not isinstance(img, np.ndarray) or img.shape != shape:
        got = getattr(img, "shape", type(img).__name__)
        raise PreprocessError(f"{name} has shape {got}, expected {shape}")


def _assemble(
    xyz: np.ndarray,
    rng: np.ndarray,
    refl: np.ndarray,
    valid: np.ndarray,
    bad: int,
    normals: str,
    max_jump_m: float,
    rel_jump: float,
    viewpoint: npt.ArrayLike,
    rays: np.ndarray | None = None,
) -> Preprocessed:
    n, nvalid = normals_planar(xyz, valid, rng, normals, max_jump_m, rel_jump, viewpoint, rays)
    return Preprocessed(
        x=xyz[0], y=xyz[1], z=xyz[2], range=rng, reflectivity=refl,
        nx=n[0], ny=n[1], nz=n[2], valid=valid, invalid_returns=bad, normal_valid=nvalid,
    )  # fmt: skip


def _source(img: np.ndarray) -> np.ndarray:
    """A flat C-contiguous view (or copy) of an image, for the kernel's gather."""
    return np.ascontiguousarray(img).reshape(-1)


def normals_settings(spec: InputSpec) -> dict[str, Any]:
    """The normals keywords of preprocess_ranges/points (method, depth-jump thresholds): the model's input
    spec decides them all, for the service, the offline tool and training alike."""
    return {"normals": spec.normals, "max_jump_m": spec.normals_max_jump_m, "rel_jump": spec.normals_rel_jump}


def preprocess_ranges(
    range_mm: np.ndarray,
    reflectivity: np.ndarray,
    geometry: SensorGeometry,
    normals: str = "forward",
    max_jump_m: float = MAX_JUMP_M,
    rel_jump: float = REL_JUMP,
    staggered: bool = True,
) -> Preprocessed:
    """An Ouster scan: STAGGERED range (uint32 mm, 0 = no return) and reflectivity (uint8) images.

    `staggered=False` takes images that are already destaggered (LidarScan.destaggered).
    One compiled sweep (kernels.scan_kernel) destaggers by the rows' pixel shifts, converts to
    metres, masks non-finite ranges, and computes points, sensor range and forward normals.
    """
    shape = (geometry.height, geometry.width)
    _check_image("range image", range_mm, shape)
    _check_image("reflectivity image", reflectivity, shape)
    if normals not in METHODS:
        raise PreprocessError(f"unknown normals method {normals!r}; known: {list(METHODS)}")
    h, w = shape
    shifts = geometry.row_shifts(staggered)
    blk = np.empty((8, h, w), np.float32)  # x y z | nx ny nz | range reflectivity: one allocation
    xyz, n, rng, refl = blk[0:3], blk[3:6], blk[6], blk[7]
    valid = np.empty(shape, bool)
    nvalid = np.empty(shape, bool)
    forward = normals == "forward"
    bad = kernels.scan_kernel(
        _source(range_mm), _source(reflectivity), shifts, geometry.direction, geometry.offset,
        geometry.sensor_origin.astype(np.float32), forward, rel_jump, max_jump_m,
        xyz, rng, refl, valid, n, nvalid,
    )  # fmt: skip
    if not forward:
        n[...], nvalid[...] = normals_planar(
            xyz, valid, rng, normals, max_jump_m, rel_jump, geometry.sensor_origin, geometry.direction
        )
    return Preprocessed(
        x=xyz[0], y=xyz[1], z=xyz[2], range=rng, reflectivity=refl,
        nx=n[0], ny=n[1], nz=n[2], valid=valid, invalid_returns=int(bad), normal_valid=nvalid,
    )  # fmt: skip


def preprocess_points(
    xyz_sensor_m: np.ndarray,
    reflectivity: np.ndarray,
    extrinsics: np.ndarray,
    normals: str = "forward",
    max_jump_m: float = MAX_JUMP_M,
    rel_jump: float = REL_JUMP,
) -> Preprocessed:
    """A point image already in image order (H, W, 3), sensor frame, metres; (0,0,0) = no return."""
    if not isinstance(xyz_sensor_m, np.ndarray) or xyz_sensor_m.ndim != 3 or xyz_sensor_m.shape[2] != 3:
        raise PreprocessError(
            f"point image has shape {getattr(xyz_sensor_m, 'shape', None)}, expected (H, W, 3)"
        )
    _check_image("reflectivity image", reflectivity, xyz_sensor_m.shape[:2])
    T = check_extrinsics(extrinsics)
    ps = np.ascontiguousarray(np.moveaxis(xyz_sensor_m, 2, 0), dtype=np.float32)
    finite = np.isfinite(ps).all(axis=0)
    bad = int(finite.size - np.count_nonzero(finite))
    if bad:
        ps[:, ~finite] = 0
    rng = np.sqrt(ps[0] * ps[0] + ps[1] * ps[1] + ps[2] * ps[2])
    valid = rng > 0
    R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
    xyz = np.ascontiguousarray(np.einsum("ij,jhw->ihw", R, ps) + t[:, None, None], dtype=np.float32)
    xyz *= valid
    refl = np.where(valid, np.nan_to_num(np.asarray(reflectivity, np.float32)), 0).astype(np.float32)
    return _assemble(
        xyz.astype(np.float32, copy=False), rng, refl, valid, bad, normals, max_jump_m, rel_jump, T[:3, 3]
    )


def _channel(p: Preprocessed, name: str) -> np.ndarray:
    plane: np.ndarray = getattr(p, name)
    return plane


def pack(p: Preprocessed, spec: InputSpec, out: np.ndarray | None = None) -> np.ndarray:
    """The model input (C, H, W) float32: spec.channels in order, (v - mean) / std, 0 where not valid.

    Reflectivity is divided by spec.reflectivity_scale first. No-return pixels are exactly 0 after
    normalisation (not -mean/std), so the network sees 0 wherever there is no data.
    """
    problem = spec.shape_mismatch(*p.shape)
    if problem is not None:
        raise PreprocessError(problem)
    c = len(spec.channels)
    if out is None:
        out = np.empty((c, *p.shape), dtype=np.float32)
    scale = np.empty(c, np.float32)
    offset = np.empty(c, np.float32)
    for i, name in enumerate(spec.channels):
        scale[i] = 1.0 / spec.std[i] / (spec.reflectivity_scale if name == "reflectivity" else 1.0)
        offset[i] = -spec.mean[i] / spec.std[i]
    planes = tuple(np.ascontiguousarray(_channel(p, name), dtype=np.float32) for name in spec.channels)
    # v * scale + offset * valid in one pass; exact 0 at invalid pixels because v is 0 there
    kernels.pack_kernel(planes, np.ascontiguousarray(p.valid, dtype=bool), scale, offset, out)
    return out


def input_stats(
    items: Iterable[Preprocessed],
    channels: tuple[str, ...] = DEFAULT_CHANNELS,
    reflectivity_scale: float = 255.0,
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per-channel mean and std over the valid pixels of all scans (for a model card's InputSpec).

    Reflectivity is scaled by 1/reflectivity_scale first, as `pack` does. A constant channel gets
    std 1 rather than 0 (InputSpec needs std > 0).
    """
    s = np.zeros(len(channels))
    sq = np.zeros(len(channels))
    n = 0
    for p in items:
        m = p.valid
        n += int(np.count_nonzero(m))
        for i, name in enumerate(channels):
            v = _channel(p, name)[m].astype(np.float64)
            if name == "reflectivity":
                v /= reflectivity_scale
            s[i] += v.sum()
            sq[i] += (v * v).sum()
    if n == 0:
        raise PreprocessError("input_stats: no valid pixels in the given scans")
    mean = s / n
    std = np.sqrt(np.maximum(sq / n - mean * mean, 0.0))
    std[std < 1e-6] = 1.0
    return tuple(float(v) for v in mean), tuple(float(v) for v in std)
