"""A sensor's roll, pitch and height from the ground it sees: a robust plane fit in the sensor frame.

    fit = fit_ground(points_sensor_frame)            # N x 3, metres, from several frames
    mount = mount_from_ground(fit, yaw_deg=0.0, x_m=1.2, y_m=0.0)

`fit_ground` finds the largest plane (RANSAC over random point triples, then least squares on its
inliers, twice) and orients its normal towards the sensor, so an upside-down sensor comes out with
roll ~180 deg. `mount_from_ground` turns it into the sensor -> vehicle Mount (R = Rz(yaw) Ry(pitch)
Rx(roll), geometry.mount_transform) that puts that plane at z = 0 with its normal along +z; yaw and
the x/y position cannot be seen from the ground and are given. Pure numpy; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forksense.lidar.mounts import Mount


class CalibrationError(ValueError):
    """Too few points, or no plane that can be the ground (one line)."""


@dataclass(frozen=True)
class GroundFit:
    normal: tuple[float, float, float]  # unit, sensor frame, pointing from the ground to the sensor
    height_m: float  # the sensor frame's origin above the plane
    inliers: int  # points within the threshold of the final plane
    points: int  # points fitted
    residual_m: float  # RMS distance of the inliers from the plane

    @property
    def roll_deg(self) -> float:
        nx, ny, nz = self.normal
        return float(np.degrees(np.arctan2(ny, nz)))

    @property
    def pitch_deg(self) -> float:
        nx, ny, nz = self.normal
        return float(np.degrees(np.arctan2(-nx, np.hypot(ny, nz))))

    @property
    def tilt_deg(self) -> float:
        """Angle between the ground normal and the sensor's z axis (0: level, 180: upside down)."""
        return float(np.degrees(np.arccos(np.clip(self.normal[2], -1.0, 1.0))))


def _plane_lsq(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane n . p + d = 0 (|n| = 1) through pts."""
    centre = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
    n = vt[2]
    return n, -float(n @ centre)


def _ransac(
    pts: np.ndarray, threshold_m: float, iterations: int, rng: np.random.Generator, min_height_m: float
) -> tuple[np.ndarray | None, float]:
    """The plane (n, d) with the most inliers among `iterations` random triples; (None, 0) if none."""
    best_n: np.ndarray | None = None
    best_d, best_count = 0.0, -1
    triples = rng.integers(0, len(pts), size=(iterations, 3))
    for i, j, k in triples:
        n = np.cross(pts[j] - pts[i], pts[k] - pts[i])
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n = n / norm
        d = -float(n @ pts[i])
        if abs(d) < min_height_m:  # a plane through the sensor cannot be its ground
            continue
        count = int(np.count_nonzero(np.abs(pts @ n + d) < threshold_m))
        if count > best_count:
            best_n, best_d, best_count = n, d, count
    return best_n, best_d


def fit_ground(
    points: np.ndarray,
    threshold_m: float = 0.08,
    iterations: int = 400,
    seed: int = 0,
    max_points: int = 60_000,
    min_height_m: float = 0.2,
) -> GroundFit:
    """The largest plane of `points` (N x 3, sensor frame), at least min_height_m from the origin."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1) & np.any(pts != 0, axis=1)]
    if len(pts) < 100:
        raise CalibrationError(f"only {len(pts)} valid points: too few for a ground-plane fit")
    rng = np.random.default_rng(seed)
    sample = pts[rng.choice(len(pts), max_points, replace=False)] if len(pts) > max_points else pts
    n, d = _ransac(sample, threshold_m, iterations, rng, min_height_m)
    if n is None:
        raise CalibrationError("no plane found away from the sensor: is the ground in view?")
    for _ in range(2):  # refine on all points: inliers of the current plane, least squares
        inl = pts[np.abs(pts @ n + d) < threshold_m]
        if len(inl) < 3:
            raise CalibrationError("the ground plane has fewer than 3 inliers after refinement")
        n, d = _plane_lsq(inl)
    dist = pts @ n + d
    inl = np.abs(dist) < threshold_m
    if d < 0:  # orient: the sensor (origin) on the positive side, so n points up from the ground
        n, d = -n, -d
    return GroundFit(
        normal=(float(n[0]), float(n[1]), float(n[2])),
        height_m=float(d),
        inliers=int(np.count_nonzero(inl)),
        points=len(pts),
        residual_m=float(np.sqrt(np.mean(dist[inl] ** 2))),
    )


def mount_from_ground(fit: GroundFit, yaw_deg: float = 0.0, x_m: float = 0.0, y_m: float = 0.0) -> Mount:
    """The Mount that levels the fitted ground: roll and pitch from its normal, z from its height."""
    return Mount(xyz_m=(x_m, y_m, fit.height_m), rpy_deg=(fit.roll_deg, fit.pitch_deg, yaw_deg))
