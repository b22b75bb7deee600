"""The OS0 return model: which rays give a return, with what range noise, reflectivity and signal.

The sensor model: signal ~ albedo cos(incidence) / r^2 against a detection threshold set so that a
10 % target fades out around 35 m; no return under 0.5 m; range noise 1.5 cm at high SNR growing to
10 cm near the threshold; random dropouts; reflectivity about 100 x albedo for diffuse surfaces and
101-255 for retroreflective paint and tape (which also return far more signal). Foliage returns from
inside the crown and drops out often. Vectorised over all pixels of a frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_RANGE_M = 0.5
FADE_ALBEDO, FADE_RANGE_M = 0.10, 35.0
THRESHOLD = FADE_ALBEDO / FADE_RANGE_M**2  # signal at which half of the returns are detected
RETRO_GAIN = 30.0  # retroreflectors return as a diffuse target of albedo ~ 30 x their albedo would
DROPOUT = 0.003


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


def detect(s: SurfaceSamples, rng: np.random.Generator | None) -> Returns:
    """Apply the detection threshold, noise and dropouts; rng None gives the noise-free model."""
    n = s.t_m.shape[0]
    finite = np.isfinite(s.t_m)
    t = np.where(finite, s.t_m, 1.0).astype(np.float32)  # float32 is ample for mm and twice as fast
    strength = np.where(s.retro > 0, RETRO_GAIN * s.albedo, s.albedo) * np.maximum(s.cos_incidence, 0.02)
    snr = strength / (t * t) / THRESHOLD
    log_snr = np.log(np.maximum(snr, 1e-12))
    if rng is None:
        valid = finite & (snr >= 1.0)
        noise = np.zeros(n, np.float32)
    else:
        p_detect = 1.0 / (1.0 + np.exp(np.clip(-log_snr / 0.25, -60.0, 60.0)))
        p_detect = np.where(s.leafy, p_detect * 0.7, p_detect) * (1.0 - DROPOUT)
        valid = finite & (rng.random(n, dtype=np.float32) < p_detect)
        sigma = np.float32(0.015) + np.float32(0.085) / np.maximum(snr, np.float32(1.0))
        noise = rng.standard_normal(n, dtype=np.float32) * sigma
        leafy = np.flatnonzero(s.leafy)
        noise[leafy] += rng.exponential(0.15, leafy.size).astype(np.float32)  # beams enter the foliage
    range_m = t + noise
    valid &= range_m >= MIN_RANGE_M
    refl = _reflectivity(s, valid, rng)
    signal = np.clip(snr * 40.0, 0, 65535).astype(np.uint16)
    return Returns(valid, np.where(valid, range_m, 0.0), refl, np.where(valid, signal, 0).astype(np.uint16))


def _reflectivity(s: SurfaceSamples, valid: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    diffuse = 100.0 * s.albedo
    jitter_d = 1.0 if rng is None else 1.0 + 0.06 * rng.standard_normal(valid.shape[0], dtype=np.float32)
    jitter_r = 0.0 if rng is None else 12.0 * rng.standard_normal(valid.shape[0], dtype=np.float32)
    value = np.where(
        s.retro > 0,
        np.clip(s.retro + jitter_r, 101, 255),
        np.clip(diffuse * jitter_d, 0, 100),
    )
    return np.where(valid, np.rint(value), 0).astype(np.uint8)
