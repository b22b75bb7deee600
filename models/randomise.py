"""Domain randomisation of preprocessed scans, so that a model trained on the simulator carries over.

Applied to the `Preprocessed` planes (vehicle frame) with their labels, after the geometric
augmentations (models/augment.py) and before normalisation; every draw comes from the item's rng, so a
run is reproducible. What is varied, and why:

- reflectivity gain and gamma: r' = 255 * gain * (r / 255) ** gamma. Real Ouster reflectivity on a yard
  sat about 3x below the simulator's (5th/50th/95th percentiles 1/8/25 against 9/31/47); a model that
  keys on absolute reflectivity fails there. Gain is log-uniform over [gain_min, gain_max].
- mount pose: the scan rotated by roll and pitch (uniform +-mount_deg) about the vehicle origin and
  shifted by dz (uniform +-mount_height_m): a truck on a slope, a loaded mast, an extrinsic calibration
  off by a little. Points and normals are rotated alike.
- range noise: each return moved along its ray (from the vehicle origin, approximately the sensor's)
  by N(0, sigma), sigma uniform in [0, range_noise_m]; range moves by the same amount.
- dropouts: a fraction (uniform up to pixel_dropout) of returns removed, and whole beams (rows) with
  probability beam_dropout each: dark, wet or grazing surfaces and a dirty window. Removed returns
  become no-return pixels (all planes 0, label 'unlabeled', ignored by the loss), exactly as a real
  missing return.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forksense.contracts.classes import IGNORE_ID
from forksense.lidar.preprocessing import Preprocessed

PLANES = ("x", "y", "z", "range", "reflectivity", "nx", "ny", "nz")


@dataclass(frozen=True)
class RandomiseConfig:
    probability: float = 0.8  # share of training items randomised at all (the rest as simulated)
    gain_min: float = 0.25
    gain_max: float = 1.5
    gamma_min: float = 0.7
    gamma_max: float = 1.5
    mount_deg: float = 2.0
    mount_height_m: float = 0.1
    range_noise_m: float = 0.03
    pixel_dropout: float = 0.1
    beam_dropout: float = 0.02


def _rotation(roll: float, pitch: float) -> np.ndarray:
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return (ry @ rx).astype(np.float32)


def _rotate(r: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, ...]:
    return tuple(r[i, 0] * a + r[i, 1] * b + r[i, 2] * c for i in range(3))


def reflectivity(refl: np.ndarray, gain: float, gamma: float) -> np.ndarray:
    """255 * gain * (r / 255) ** gamma, clipped to the 8-bit range."""
    r = np.clip(refl.astype(np.float32) / 255.0, 0.0, 1.0)
    return np.clip(255.0 * gain * r**gamma, 0.0, 255.0).astype(np.float32)


def mount_pose(p: Preprocessed, roll: float, pitch: float, dz: float) -> dict[str, np.ndarray]:
    """Planes of the scan seen from a mount rolled / pitched (radians) and raised by dz."""
    rot = _rotation(roll, pitch)
    x, y, z = _rotate(rot, p.x, p.y, p.z)
    nx, ny, nz = _rotate(rot, p.nx, p.ny, p.nz)
    return {"x": x, "y": y, "z": z + np.float32(dz), "nx": nx, "ny": ny, "nz": nz}


def range_noise(planes: dict[str, np.ndarray], sigma: float, rng: np.random.Generator) -> None:
    """Move each return along its ray by N(0, sigma) (in place)."""
    norm = np.sqrt(planes["x"] ** 2 + planes["y"] ** 2 + planes["z"] ** 2)
    delta = rng.normal(0.0, sigma, norm.shape).astype(np.float32)
    scale = np.where(norm > 1e-3, 1.0 + delta / np.maximum(norm, 1e-3), 1.0).astype(np.float32)
    for name in ("x", "y", "z"):
        planes[name] = planes[name] * scale
    planes["range"] = np.maximum(planes["range"] + delta, 0.0)


def dropout_mask(shape: tuple[int, int], cfg: RandomiseConfig, rng: np.random.Generator) -> np.ndarray:
    """True where a return is removed: random pixels and whole rows."""
    drop = rng.random(shape) < rng.uniform(0.0, cfg.pixel_dropout)
    drop |= (rng.random(shape[0]) < cfg.beam_dropout)[:, None]
    return drop


def randomise(
    p: Preprocessed, labels: np.ndarray, cfg: RandomiseConfig, rng: np.random.Generator
) -> tuple[Preprocessed, np.ndarray]:
    """One random draw of every randomisation above (or the scan unchanged, 1 - probability)."""
    if rng.random() >= cfg.probability:
        return p, labels
    deg = np.radians(cfg.mount_deg)
    roll, pitch = rng.uniform(-deg, deg, 2)
    planes = mount_pose(
        p, float(roll), float(pitch), float(rng.uniform(-cfg.mount_height_m, cfg.mount_height_m))
    )
    planes["range"] = np.asarray(p.range, np.float32)
    gain = float(np.exp(rng.uniform(np.log(cfg.gain_min), np.log(cfg.gain_max))))
    planes["reflectivity"] = reflectivity(
        p.reflectivity, gain, float(rng.uniform(cfg.gamma_min, cfg.gamma_max))
    )
    range_noise(planes, float(rng.uniform(0.0, cfg.range_noise_m)), rng)
    keep = p.valid & ~dropout_mask(p.shape, cfg, rng)
    for name in PLANES:
        planes[name] = np.where(keep, planes[name], 0.0).astype(np.float32)
    normal_valid = None if p.normal_valid is None else p.normal_valid & keep
    out = Preprocessed(**planes, valid=keep, invalid_returns=p.invalid_returns, normal_valid=normal_valid)
    return out, np.where(keep, labels, IGNORE_ID).astype(labels.dtype)
