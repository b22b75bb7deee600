"""Sensor geometry: per-pixel ray lookup in the vehicle frame, destaggering, rigid transforms.

`SensorGeometry` is built once per sensor (and again only when its metadata changes) from ouster-sdk's
own `XYZLut`, so the intrinsics are the SDK's, not a re-implementation. The mounting pose (sensor frame
to ISO 8855 vehicle frame, docs/external.md) is folded into the lookup, so a scan costs one multiply-add
per coordinate: p_v = (R d) r + (R o + t). The lookup is stored destaggered and planar (3 x H x W), so that
only the range and reflectivity images need destaggering and each coordinate is a contiguous image.

Pure numpy (ouster-sdk only to read metadata); no Zenoh, no protobuf.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING

import cv2
import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:  # the SDK is imported where it is used: point sources do not need it
    from ouster.sdk import core

_SDK_DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.uint32), np.dtype(np.float32))


class PreprocessError(ValueError):
    """Input that preprocessing cannot use: wrong shapes, bad metadata, bad extrinsics."""


def check_extrinsics(extrinsics: np.ndarray) -> np.ndarray:
    """A 4x4 rigid transform as float64, or PreprocessError saying what is wrong with it."""
    T = np.asarray(extrinsics, dtype=np.float64)
    if T.shape != (4, 4):
        raise PreprocessError(f"extrinsics must be 4x4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise PreprocessError("extrinsics contain NaN or inf")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise PreprocessError("extrinsics rotation is not orthonormal with det +1")
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise PreprocessError(f"extrinsics last row must be [0 0 0 1], got {T[3].tolist()}")
    return T


def mount_transform(
    xyz_m: npt.ArrayLike = (0.0, 0.0, 0.0), rpy_deg: npt.ArrayLike = (0.0, 0.0, 0.0)
) -> np.ndarray:
    """Sensor -> vehicle 4x4 from a mounting position and roll/pitch/yaw: R = Rz(yaw) Ry(pitch) Rx(roll).

    A positive pitch tilts the sensor's x axis down (ISO 8855, y left). Same convention as the simulator.
    """
    r, p, y = np.deg2rad(np.asarray(rpy_deg, dtype=np.float64))
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = rz @ ry @ rx
    T[:3, 3] = xyz_m
    return T


def transform_points(xyz: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to points (..., 3); keeps float32 input float32."""
    T = np.asarray(T, dtype=np.float64)
    dtype: npt.DTypeLike = xyz.dtype if xyz.dtype in (np.float32, np.float64) else np.float64
    R = T[:3, :3].astype(dtype)
    t = T[:3, 3].astype(dtype)
    out: np.ndarray = (xyz.astype(dtype, copy=False) @ R.T + t).astype(dtype, copy=False)
    return out


@lru_cache(maxsize=16)
def _destagger_index(shifts: tuple[int, ...], width: int, inverse: bool) -> np.ndarray:
    """Flat gather index: out.flat[k] = img.flat[idx[k]] (rows rolled by their shift)."""
    s = np.asarray(shifts, dtype=np.int64)[:, None]
    cols = np.arange(width, dtype=np.int64)[None, :]
    src = (cols + s) % width if inverse else (cols - s) % width
    rows = np.arange(len(shifts), dtype=np.int64)[:, None] * width
    return (rows + src).astype(np.intp)


def destagger(img: np.ndarray, shifts: npt.ArrayLike, inverse: bool = False) -> np.ndarray:
    """Roll row i of an (H, W) or (H, W, C) image by shifts[i]; equals ouster.sdk.core.destagger."""
    shifts = tuple(int(s) for s in np.asarray(shifts).ravel())
    if img.ndim < 2 or img.shape[0] != len(shifts):
        raise PreprocessError(f"image of shape {img.shape} does not match {len(shifts)} pixel shifts")
    h, w = img.shape[:2]
    idx = _destagger_index(shifts, w, inverse)
    flat = img.reshape(h * w, *img.shape[2:])
    return np.take(flat, idx, axis=0)


@dataclass(eq=False)
class SensorGeometry:
    """Destaggered per-pixel rays of one sensor, already in the vehicle frame.

    direction: (3, H, W) float32 unit vectors R d; offset: (3, H, W) float32 beam origins R o + t (m);
    a point is direction * range_m + offset. `ray_dot_offset` and `offset_sq` are the sensor-frame
    d.o and |o|^2, so that the Euclidean range from the sensor origin is sqrt(r^2 + 2 r d.o + |o|^2)
    without a second point image.
    """

    direction: np.ndarray
    offset: np.ndarray
    pixel_shift_by_row: np.ndarray
    extrinsics: np.ndarray
    ray_dot_offset: np.ndarray
    offset_sq: np.ndarray
    metadata_sha256: str = ""
    _two_ray_dot_offset: np.ndarray = field(default=None, repr=False)  # type: ignore[arg-type]
    _sdk_info: core.SensorInfo | None = field(
        default=None, repr=False
    )  # ouster SensorInfo: its destagger is ~3x faster

    @property
    def height(self) -> int:
        return int(self.direction.shape[1])

    @property
    def width(self) -> int:
        return int(self.direction.shape[2])

    @property
    def sensor_origin(self) -> np.ndarray:
        """The sensor frame's origin in the vehicle frame (the viewpoint normals face)."""
        return self.extrinsics[:3, 3].copy()

    @classmethod
    def from_rays(
        cls,
        direction_hw3: np.ndarray,
        offset_hw3: np.ndarray,
        pixel_shift_by_row: npt.ArrayLike,
        extrinsics: np.ndarray,
        metadata_sha256: str = "",
    ) -> SensorGeometry:
        """From destaggered sensor-frame rays (H, W, 3): unit directions and beam origins in metres."""
        T = check_extrinsics(extrinsics)
        d = np.asarray(direction_hw3, dtype=np.float64)
        o = np.asarray(offset_hw3, dtype=np.float64)
        shifts = np.ascontiguousarray(pixel_shift_by_row, dtype=np.int64).ravel()
        if d.ndim != 3 or d.shape[2] != 3 or o.shape != d.shape or len(shifts) != d.shape[0]:
            raise PreprocessError(
                f"rays {d.shape} / offsets {o.shape} / {len(shifts)} pixel shifts are inconsistent"
            )
        R, t = T[:3, :3], T[:3, 3]
        dv = np.einsum("ij,hwj->ihw", R, d)
        ov = np.einsum("ij,hwj->ihw", R, o) + t[:, None, None]
        geo = cls(
            direction=np.ascontiguousarray(dv, dtype=np.float32),
            offset=np.ascontiguousarray(ov, dtype=np.float32),
            pixel_shift_by_row=shifts,
            extrinsics=T,
            ray_dot_offset=np.einsum("hwj,hwj->hw", d, o).astype(np.float32),
            offset_sq=np.einsum("hwj,hwj->hw", o, o).astype(np.float32),
            metadata_sha256=metadata_sha256,
        )
        geo._two_ray_dot_offset = 2.0 * geo.ray_dot_offset
        return geo

    @classmethod
    def from_metadata(cls, metadata_json: str, extrinsics: np.ndarray) -> SensorGeometry:
        """From an Ouster metadata JSON string (as the sensor or a recording provides it)."""
        from ouster.sdk import core  # only here: the SDK is not needed for point sources

        try:
            info = core.SensorInfo(metadata_json)
        except Exception as exc:  # the SDK raises several types for unreadable JSON
            raise PreprocessError(f"cannot read sensor metadata: {exc}") from exc
        h, w = info.h, info.w
        lut = core.XYZLut(info, use_extrinsics=False)
        # The LUT zeroes range 0 (no return), so evaluate it at 1 m and 2 m: xyz = d r + o is affine
        # in r, which makes the two evaluations give d and o exactly.
        one = np.full((h, w), 1000, dtype=np.uint32)
        p1, p2 = lut(one), lut(2 * one)
        d_per_m = p2 - p1
        o = p1 - d_per_m
        shifts = np.asarray(info.format.pixel_shift_by_row, dtype=np.int64)
        sha = hashlib.sha256(metadata_json.encode()).hexdigest()
        geo = cls.from_rays(destagger(d_per_m, shifts), destagger(o, shifts), shifts, extrinsics, sha)
        geo._sdk_info = info
        return geo

    def destagger(self, img: np.ndarray) -> np.ndarray:
        """Destagger an (H, W) or (H, W, C) image of this sensor with the cached index."""
        if img.shape[:2] != (self.height, self.width):
            raise PreprocessError(
                f"image of shape {img.shape[:2]} does not match the sensor's {self.height}x{self.width}"
            )
        if self._sdk_info is not None and img.dtype in _SDK_DTYPES:
            from ouster.sdk import core

            return core.destagger(self._sdk_info, np.ascontiguousarray(img))
        return destagger(img, self.pixel_shift_by_row)

    def row_shifts(self, staggered: bool = True) -> np.ndarray:
        """(H,) int64 destagger shifts: out[i, j] = img[i, (j - shift[i]) mod W]; 0 if not staggered."""
        if not staggered:
            return np.zeros(self.height, np.int64)
        return self.pixel_shift_by_row

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    def points(self, range_m: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """Vehicle-frame points (3, H, W) float32 for a destaggered range image in metres (0 stays 0)."""
        mask = (range_m > 0 if valid is None else valid).view(np.uint8)
        out = np.zeros((3, self.height, self.width), dtype=np.float32)
        for k in range(3):
            # two fused passes: out = d r, then out += o where there is a return (no return stays 0)
            cv2.accumulateProduct(self.direction[k], range_m, out[k])
            cv2.accumulate(self.offset[k], out[k], mask)
        return out

    def sensor_range(self, range_m: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """Euclidean distance (m) of each point from the sensor frame's origin, 0 where range is 0."""
        mask = (range_m > 0 if valid is None else valid).view(np.uint8)
        r2 = cv2.multiply(range_m, range_m)
        cv2.accumulateProduct(self._two_ray_dot_offset, range_m, r2)
        cv2.accumulate(self.offset_sq, r2, mask)
        out = np.zeros_like(r2)
        cv2.copyTo(np.sqrt(r2, out=r2), mask, out)
        return out
