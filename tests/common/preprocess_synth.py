"""Analytic test scenes for the preprocessing tests: a nominal spinning sensor and exact ray casts.

Not a simulator: planes, spheres and vertical cylinders hit by the sensor's own rays (as
SensorGeometry holds them, vehicle frame), so the true point and normal of every pixel are known.
"""

from __future__ import annotations

import numpy as np

from forksense.lidar.geometry import SensorGeometry


def mount(x=0.0, y=0.0, z=0.0, yaw_deg=0.0, pitch_deg=0.0, roll_deg=0.0) -> np.ndarray:
    """Sensor-to-vehicle 4x4: R = Rz(yaw) Ry(pitch) Rx(roll), then translation."""
    cy, sy = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    cp, sp = np.cos(np.deg2rad(pitch_deg)), np.sin(np.deg2rad(pitch_deg))
    cr, sr = np.cos(np.deg2rad(roll_deg)), np.sin(np.deg2rad(roll_deg))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    T = np.eye(4)
    T[:3, :3] = rz @ ry @ rx
    T[:3, 3] = [x, y, z]
    return T


def sensor_rays(h=32, w=256, top_deg=45.0, bottom_deg=-45.0) -> tuple[np.ndarray, np.ndarray]:
    """Destaggered unit rays (H, W, 3) of a spinning sensor, row 0 the top beam, azimuth decreasing
    with the column as on an Ouster; and beam origins (all zero)."""
    alt = np.deg2rad(np.linspace(top_deg, bottom_deg, h))[:, None]
    az = -2 * np.pi * np.arange(w)[None, :] / w
    d = np.stack([np.cos(alt) * np.cos(az), np.cos(alt) * np.sin(az), np.sin(alt) + 0 * az], axis=-1)
    return d, np.zeros_like(d)


def geometry(extrinsics=None, h=32, w=256, shifts=None, **angles) -> SensorGeometry:
    d, o = sensor_rays(h, w, **angles)
    if shifts is None:
        shifts = (np.arange(h) % 4) * 3 - 4  # staggered like an OS0: small per-row column shifts
    return SensorGeometry.from_rays(d, o, shifts, np.eye(4) if extrinsics is None else extrinsics)


def plane(origin, dirs, normal, offset):
    """Hit distance of rays with the plane normal . p = offset (inf where missed)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    denom = np.einsum("k,k...->...", n, dirs)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (offset - np.einsum("k,k...->...", n, origin)) / denom
    t = np.where((t > 0) & np.isfinite(t), t, np.inf)
    normals = np.broadcast_to(n[:, None, None], dirs.shape)
    return t, normals


def sphere(origin, dirs, center, radius):
    c = np.asarray(center, float)[:, None, None]
    oc = origin - c
    b = (dirs * oc).sum(0)
    disc = b * b - ((oc * oc).sum(0) - radius**2)
    t = -b - np.sqrt(np.maximum(disc, 0))
    t = np.where((disc > 0) & (t > 0), t, np.inf)
    p = origin + dirs * np.where(np.isfinite(t), t, 0)
    return t, (p - c) / radius


def cylinder(origin, dirs, center_xy, radius):
    """A vertical cylinder (axis parallel to z through center_xy)."""
    c = np.asarray([*center_xy, 0.0])[:, None, None]
    oc2, d2 = (origin - c)[:2], dirs[:2]
    a = (d2 * d2).sum(0)
    b = (d2 * oc2).sum(0)
    disc = b * b - a * ((oc2 * oc2).sum(0) - radius**2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-b - np.sqrt(np.maximum(disc, 0))) / a
    t = np.where((disc > 0) & (t > 0) & np.isfinite(t), t, np.inf)
    p = origin + dirs * np.where(np.isfinite(t), t, 0)
    n = p - c
    n[2] = 0
    return t, n / radius


def cast(geo: SensorGeometry, *shapes, max_range_m=80.0):
    """Nearest hit of the geometry's rays over shapes (each a callable (origin, dirs) -> (t, n)).

    Returns destaggered range (H, W) float64 m (0 = no hit) and true normals (3, H, W)."""
    origin = geo.offset.astype(np.float64)
    dirs = geo.direction.astype(np.float64)
    best = np.full(dirs.shape[1:], np.inf)
    normals = np.zeros(dirs.shape)
    for shape in shapes:
        t, n = shape(origin, dirs)
        closer = t < best
        best = np.where(closer, t, best)
        normals = np.where(closer, n, normals)
    best[best > max_range_m] = np.inf
    hit = np.isfinite(best)
    # orient the truth towards the sensor as the code under test does
    normals = normals * np.where((normals * dirs).sum(0) > 0, -1.0, 1.0)
    return np.where(hit, best, 0.0), normals * hit


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between (3, ...) unit vectors, degrees."""
    return np.degrees(np.arccos(np.clip((a * b).sum(0), -1, 1)))
