"""Geometrically consistent augmentations on preprocessed scans, applied BEFORE normalisation.

Every operation acts on a `Preprocessed` (vehicle-frame x, y, z, range, reflectivity, normals, valid)
together with its label image, so that the image layout and the 3D channels stay consistent:

- azimuth roll: the columns are rolled by `shift` and x, y, nx, ny are rotated about the vehicle z axis
  by the angle that shift spans (sign from the scan's own azimuth direction), so a rolled scan is a scan
  of a rotated world; nz, z, range and reflectivity are unchanged. Angles are radians throughout (the
  authors mixed degrees and radians).
- flip: the image is mirrored left-right and y, ny are negated (a mirrored world).
- azimuth crop: a window of columns, wrapping around the 360 degree seam.

These are exact for a sensor whose z axis is the vehicle's z axis and approximate for a tilted mount:
the result is still a physically plausible scan, which is what augmentation needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forksense.lidar.preprocessing import Preprocessed

PLANES = ("x", "y", "z", "range", "reflectivity", "nx", "ny", "nz")


def _with(p: Preprocessed, **planes: np.ndarray) -> Preprocessed:
    """A copy of p with some planes replaced (valid and normal_valid follow the column operation)."""
    kw = {name: planes.get(name, getattr(p, name)) for name in (*PLANES, "valid")}
    normal_valid = planes.get("normal_valid", p.normal_valid)
    return Preprocessed(**kw, invalid_returns=p.invalid_returns, normal_valid=normal_valid)


def _columns(p: Preprocessed, labels: np.ndarray, index: np.ndarray) -> tuple[Preprocessed, np.ndarray]:
    """The scan and labels restricted to / reordered by a column index array."""
    planes = {name: np.ascontiguousarray(getattr(p, name)[:, index]) for name in (*PLANES, "valid")}
    if p.normal_valid is not None:
        planes["normal_valid"] = np.ascontiguousarray(p.normal_valid[:, index])
    return _with(p, **planes), np.ascontiguousarray(labels[:, index])


def azimuth_direction(p: Preprocessed) -> float:
    """+1 if azimuth (atan2(y, x)) grows with the column index, -1 if it falls (Ouster: falls)."""
    az = np.arctan2(p.y, p.x)
    step = np.angle(np.exp(1j * (az[:, 1:] - az[:, :-1])))  # wrapped column-to-column change
    ok = p.valid[:, 1:] & p.valid[:, :-1]
    if not ok.any():
        return -1.0
    return 1.0 if float(np.median(step[ok])) > 0 else -1.0


def rotate_z(p: Preprocessed, angle_rad: float) -> Preprocessed:
    """Rotate points and normals about the vehicle z axis (invalid pixels stay exactly 0)."""
    c, s = np.float32(np.cos(angle_rad)), np.float32(np.sin(angle_rad))
    return _with(
        p,
        x=c * p.x - s * p.y,
        y=s * p.x + c * p.y,
        nx=c * p.nx - s * p.ny,
        ny=s * p.nx + c * p.ny,
    )


def roll(
    p: Preprocessed, labels: np.ndarray, shift: int, direction: float
) -> tuple[Preprocessed, np.ndarray]:
    """Roll the columns by `shift` (np.roll semantics) and rotate the 3D channels to match."""
    width = p.shape[1]
    index = (np.arange(width) - shift) % width
    rolled, lab = _columns(p, labels, index)
    return rotate_z(rolled, direction * 2.0 * np.pi * shift / width), lab


def flip(p: Preprocessed, labels: np.ndarray) -> tuple[Preprocessed, np.ndarray]:
    """Mirror left-right and negate y and ny."""
    mirrored, lab = _columns(p, labels, np.arange(p.shape[1])[::-1])
    return _with(mirrored, y=-mirrored.y, ny=-mirrored.ny), lab


def crop(p: Preprocessed, labels: np.ndarray, start: int, width: int) -> tuple[Preprocessed, np.ndarray]:
    """Columns start .. start + width - 1, wrapping around the seam."""
    return _columns(p, labels, (start + np.arange(width)) % p.shape[1])


@dataclass(frozen=True)
class AugmentConfig:
    crop_width: int | None = 512  # None or >= width: the full scan
    roll: bool = True
    flip_probability: float = 0.5
    # Rare classes (persons cover about 0.01 % of a yard scan's pixels): with this probability a crop is
    # centred near a random pixel of one of them, when the scan has any.
    focus_classes: tuple[int, ...] = ()
    focus_probability: float = 0.0


def crop_start(labels: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator) -> int:
    """A uniform crop start, or one that puts a random focus-class pixel inside the crop."""
    width = labels.shape[1]
    if cfg.focus_classes and rng.random() < cfg.focus_probability:
        cols = np.flatnonzero(np.isin(labels, cfg.focus_classes).any(axis=0))
        if cols.size:
            centre = int(rng.choice(cols))
            return (
                int(centre - rng.integers(cfg.crop_width // 8, cfg.crop_width - cfg.crop_width // 8)) % width
            )
    return int(rng.integers(width))


def augment(
    p: Preprocessed, labels: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator, direction: float
) -> tuple[Preprocessed, np.ndarray]:
    """Random roll (uniform over the full circle), flip and crop, in that order."""
    width = p.shape[1]
    if cfg.roll:
        shift = int(rng.integers(width))
        if cfg.crop_width and cfg.crop_width < width:
            # Rolling then cropping equals cropping at a shifted start: only the rotation of the 3D
            # channels needs doing, on the small crop (the start is uniform or focus-chosen either way).
            p, labels = crop(p, labels, crop_start(labels, cfg, rng), cfg.crop_width)
            p = rotate_z(p, direction * 2.0 * np.pi * shift / width)
        else:
            p, labels = roll(p, labels, shift, direction)
    elif cfg.crop_width and cfg.crop_width < width:
        p, labels = crop(p, labels, crop_start(labels, cfg, rng), cfg.crop_width)
    if rng.random() < cfg.flip_probability:
        p, labels = flip(p, labels)
    return p, labels
