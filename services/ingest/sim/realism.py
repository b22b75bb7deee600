"""How a frame looks to the sensor, measured the same way on real and simulated scans.

Used by bench/bench_sim_real.py (sim and real side by side) and the simulator's calibration tests.
A frame is split by a ground-plane fit (RANSAC, seeded) into ground returns (within 0.15 m of the
plane) and returns 0.3-3 m above it; per part: reflectivity and range samples. Distances between two
samples of integers or ranges: Wasserstein-1 (area between the CDFs) and Kolmogorov-Smirnov (largest
CDF gap). Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROW_BANDS = 8
NEAR_M = 2.0  # returns nearer than this are mostly the carrying vehicle itself; kept out of the histograms


@dataclass(frozen=True)
class FrameStats:
    valid_share: float
    band_valid: np.ndarray  # (ROW_BANDS,) valid share per band of beam rows, top band first
    near_share: float  # share of returns nearer than NEAR_M
    refl: dict[str, np.ndarray]  # "all" / "ground" / "above": reflectivity of returns beyond NEAR_M
    range_m: np.ndarray  # ranges of returns beyond NEAR_M
    plane: tuple[np.ndarray, float]  # ground normal (sensor frame, up) and offset: n . x + d = height


def fit_ground(xyz: np.ndarray, seed: int = 0, trials: int = 400, tol_m: float = 0.1):
    """The plane n . x + d = 0 with most points within tol_m that has almost nothing below it (a wall or
    a facade has as much on either side), n oriented so the points are above."""
    rng = np.random.default_rng(seed)
    pts = xyz[rng.choice(len(xyz), min(len(xyz), 20000), replace=False)]
    best, plane = -1, (np.array([0.0, 0.0, 1.0]), 0.0)
    for _ in range(trials):
        p = pts[rng.choice(len(pts), 3, replace=False)]
        n = np.cross(p[1] - p[0], p[2] - p[0])
        norm = np.linalg.norm(n)
        if norm < 1e-6:
            continue
        n = n / norm
        d = -float(n @ p[0])
        dist = pts @ n + d
        if np.median(dist) < 0:
            n, d, dist = -n, -d, -dist
        count = int((np.abs(dist) < tol_m).sum())
        if count > best and (dist < -0.3).mean() < 0.03:
            best, plane = count, (n, d)
    return plane


def frame_stats(range_mm: np.ndarray, reflectivity: np.ndarray, xyz: np.ndarray) -> FrameStats:
    """Statistics of one staggered or destaggered frame (H x W images, xyz in the sensor frame)."""
    r = range_mm.astype(np.float64) / 1000.0
    valid = r > 0
    h = r.shape[0]
    bands = np.array([valid[b].mean() for b in np.array_split(np.arange(h), ROW_BANDS)])
    far = valid & (r >= NEAR_M)
    pts = xyz.reshape(-1, 3)[far.reshape(-1)]
    fit = far & (r < 25.0)
    n, d = fit_ground(xyz.reshape(-1, 3)[fit.reshape(-1)] if fit.sum() > 100 else pts)
    height = pts @ n + d
    refl = reflectivity[far].astype(np.int64)
    parts = {
        "all": refl,
        "ground": refl[np.abs(height) < 0.15],
        "above": refl[(height > 0.3) & (height < 3.0)],
    }
    near = float((valid & (r < NEAR_M)).sum() / max(int(valid.sum()), 1))
    return FrameStats(float(valid.mean()), bands, near, parts, r[far], (n, d))


def percentiles(x: np.ndarray, q=(5, 25, 50, 75, 95)) -> np.ndarray:
    return np.percentile(x, q) if len(x) else np.full(len(q), np.nan)


def wasserstein(a: np.ndarray, b: np.ndarray) -> float:
    """Wasserstein-1 distance between two 1-D samples (area between their empirical CDFs)."""
    if len(a) == 0 or len(b) == 0:
        return float("nan")
    grid = np.sort(np.concatenate([a, b]).astype(np.float64))
    fa = np.searchsorted(np.sort(a), grid[:-1], side="right") / len(a)
    fb = np.searchsorted(np.sort(b), grid[:-1], side="right") / len(b)
    return float(np.sum(np.abs(fa - fb) * np.diff(grid)))


def ks(a: np.ndarray, b: np.ndarray) -> float:
    """Kolmogorov-Smirnov statistic: the largest gap between the two empirical CDFs."""
    if len(a) == 0 or len(b) == 0:
        return float("nan")
    grid = np.concatenate([a, b])
    fa = np.searchsorted(np.sort(a), grid, side="right") / len(a)
    fb = np.searchsorted(np.sort(b), grid, side="right") / len(b)
    return float(np.max(np.abs(fa - fb)))


def mount_from_plane(normal: np.ndarray, d: float) -> np.ndarray:
    """A sensor -> vehicle transform that puts a sensor at height d above flat ground with the ground
    normal it measured (normal, sensor frame): the real sensor's tilt and height, rebuilt for the sim."""
    n = np.asarray(normal, np.float64) / np.linalg.norm(normal)
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(n, z), float(n @ z)
    if np.linalg.norm(v) < 1e-9:
        rot = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        rot = np.eye(3) + k + k @ k / (1 + c)  # Rodrigues: rotates n onto z
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = (1.3, 0.0, d)
    return out
