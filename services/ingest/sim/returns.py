"""The OS0 return model: which rays give a return, with what range noise, reflectivity and signal.

Constants come from calibration.yaml (each with the real recording and statistic it was fitted to).
Signal ~ albedo cos(incidence) / r^2 against a detection threshold set so that a 10 % target fades out
around 35 m; no return under 0.5 m and fewer, darker ones up to 0.9 m (near-range
blindness); returns fade out at grazing incidence; range noise 1.5 cm at high SNR growing to 10 cm near
the threshold; random dropouts. Reflectivity is 100 x albedo x cos(incidence) with a lognormal speckle
for diffuse surfaces (Ouster reflectivity is range- but not incidence-compensated) and 101-255 for
retroreflective paint and tape (which also return far more signal). Foliage returns from inside the clump,
reads darker (the leaves only partly fill the beam) and drops out often. Vectorised over a frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.ingest.sim.materials import calibration

_C = calibration()
_DET, _REF, _NOISE = _C["detection"], _C["reflectivity"], _C["range_noise"]
MIN_RANGE_M = float(_DET["min_range_m"])
NEAR_BLIND_M = float(_DET["near_blind_m"])
THRESHOLD = float(_DET["fade_albedo"]) / float(_DET["fade_range_m"]) ** 2  # half the returns detected here
RETRO_GAIN = float(_DET["retro_gain"])
DROPOUT = float(_DET["dropout"])
GRAZING_COS = float(_DET["grazing_cos"])


@dataclass(frozen=True)
class SurfaceSamples:
    """Per-ray inputs: cast distance, incidence cosine, material."""

    t_m: np.ndarray  # inf = nothing hit
    cos_incidence: np.ndarray
    albedo: np.ndarray
    retro: np.ndarray  # 0 or 101..255
    leafy: np.ndarray  # bool


@dataclass(frozen=True)
class Returns:
    valid: np.ndarray  # bool
    range_m: np.ndarray  # measured (noisy) range, 0 where invalid
    reflectivity: np.ndarray  # uint8
    signal: np.ndarray  # uint16 (photon-count-like)


def snr_of(s: SurfaceSamples, t: np.ndarray) -> np.ndarray:
    strength = np.where(s.retro > 0, RETRO_GAIN * s.albedo, s.albedo) * np.maximum(s.cos_incidence, 0.02)
    return (strength / (t * t) / THRESHOLD).astype(np.float32)


def detect(s: SurfaceSamples, rng: np.random.Generator | None) -> Returns:
    """Apply the detection threshold, noise and dropouts; rng None gives the noise-free model."""
    finite = np.isfinite(s.t_m)
    t = np.where(finite, s.t_m, 1.0).astype(np.float32)  # float32 is ample for mm and twice as fast
    snr = snr_of(s, t)
    if rng is None:
        valid = finite & (snr >= 1.0)
        noise = np.zeros(t.shape[0], np.float32)
    else:
        valid = finite & (rng.random(t.shape[0], dtype=np.float32) < _p_detect(s, t, snr))
        noise = _range_noise(s, snr, rng)
    range_m = t + noise
    valid &= range_m >= MIN_RANGE_M
    refl = _reflectivity(s, t, valid, rng)
    signal = np.clip(snr * 40.0, 0, 65535).astype(np.uint16)
    return Returns(valid, np.where(valid, range_m, 0.0), refl, np.where(valid, signal, 0).astype(np.uint16))


def _p_detect(s: SurfaceSamples, t: np.ndarray, snr: np.ndarray) -> np.ndarray:
    """Probability of a return: a logistic in log SNR, less in foliage, at grazing incidence and near."""
    log_snr = np.log(np.maximum(snr, np.float32(1e-12)))
    p = 1.0 / (1.0 + np.exp(np.clip(-log_snr / 0.25, -60.0, 60.0)))
    p = np.where(s.leafy, p * np.float32(_DET["leafy_detect"]), p) * np.float32(1.0 - DROPOUT)
    graze = np.clip(s.cos_incidence / np.float32(GRAZING_COS), 0.0, 1.0)
    p = np.where(s.retro > 0, p, p * graze * graze)  # retroreflectors return at any angle
    return np.where(t < NEAR_BLIND_M, p * np.float32(0.6), p)


def _range_noise(s: SurfaceSamples, snr: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    floor, low = np.float32(_NOISE["sigma_floor_m"]), np.float32(_NOISE["sigma_low_snr_m"])
    sigma = floor + low / np.maximum(snr, np.float32(1.0))
    noise = rng.standard_normal(snr.shape[0], dtype=np.float32) * sigma
    leafy = np.flatnonzero(s.leafy)  # beams enter the foliage
    noise[leafy] += rng.exponential(float(_DET["leafy_depth_m"]), leafy.size).astype(np.float32)
    return noise


def _reflectivity(s: SurfaceSamples, t: np.ndarray, valid: np.ndarray, rng) -> np.ndarray:
    n = valid.shape[0]
    cos = np.clip(s.cos_incidence, 0.0, 1.0) ** np.float32(_REF["cos_exponent"])
    diffuse = np.float32(100.0) * s.albedo * cos
    lo, hi = (np.float32(v) for v in _REF["partial_fill"])
    fill = (lo + hi) / 2 if rng is None else lo + (hi - lo) * rng.random(n, dtype=np.float32)
    diffuse = np.where(s.leafy, diffuse * fill, diffuse)
    diffuse = np.where(t < NEAR_BLIND_M, diffuse * np.float32(0.3), diffuse)
    if rng is not None:
        diffuse = diffuse * np.exp(
            np.float32(_REF["speckle_sigma"]) * rng.standard_normal(n, dtype=np.float32)
        )
        retro = s.retro + np.float32(_REF["retro_sigma"]) * rng.standard_normal(n, dtype=np.float32)
    else:
        retro = s.retro
    value = np.where(s.retro > 0, np.clip(retro, 101, 255), np.clip(diffuse, 1, 100))
    return np.where(valid, np.rint(value), 0).astype(np.uint8)
