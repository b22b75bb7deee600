"""A tiny synthetic yard written in SemanticKITTI layout, for the model tests.

Each scan is ray-cast analytically (ground plane, a cylindrical building wall, a box-shaped person,
a painted lane stripe that only reflectivity shows), so labels follow from geometry and reflectivity
and a tiny network can learn them within a few steps.
"""

from __future__ import annotations

import json

import numpy as np

from forksense.lidar import kitti

H, W = 16, 64
SENSOR_HEIGHT_M = 1.5
META = json.dumps({"lidar_data_format": {"pixels_per_column": H, "columns_per_frame": W}})


def synthetic_scan(seed: int, h: int = H, w: int = W):
    """(xyz sensor frame (h, w, 3), reflectivity uint8, labels uint8) of a tiny analytic yard."""
    rng = np.random.default_rng(seed)
    elev = np.radians(np.linspace(20, -35, h))[:, None]
    az = np.linspace(np.pi, -np.pi, w, endpoint=False)[None, :]  # Ouster: azimuth falls with the column
    d = np.stack(np.broadcast_arrays(np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev)), -1)
    horiz = np.hypot(d[..., 0], d[..., 1])
    inf = np.full((h, w), np.inf)
    t_ground = np.where(d[..., 2] < 0, SENSOR_HEIGHT_M / np.maximum(-d[..., 2], 1e-9), inf)
    t_wall = rng.uniform(7.0, 9.0) / horiz
    t_wall = np.where(SENSOR_HEIGHT_M + t_wall * d[..., 2] < 4.0, t_wall, inf)  # wall 4 m high
    person_az = rng.uniform(-np.pi, np.pi)
    in_sector = np.abs(np.angle(np.exp(1j * (az - person_az)))) < 0.25
    t_person = np.where(in_sector, 3.5 / horiz, inf)
    t_person = np.where(SENSOR_HEIGHT_M + t_person * d[..., 2] < 1.8, t_person, inf)
    t = np.stack([t_ground, t_wall, t_person])
    hit = np.argmin(t, axis=0)
    tmin = np.min(t, axis=0)
    ret = np.isfinite(tmin)
    xyz = np.where(ret[..., None], d * np.where(ret, tmin, 0)[..., None], 0).astype(np.float32)
    labels = np.choose(hit, [5, 9, 3]).astype(np.uint8)
    stripe = (hit == 0) & (np.abs(xyz[..., 1] - rng.uniform(-2, 2)) < 0.6)
    labels[stripe] = 7
    refl = np.choose(hit, [30, 60, 90]).astype(np.uint8)
    refl[stripe] = 200
    labels[~ret], refl[~ret] = 0, 0
    return xyz, refl, labels


def write_tiny_dataset(root, sequences=(0, 1, 2), frames=4, h=H, w=W):
    """Sequences 0.. as train/valid/test (the first, second and remaining ones)."""
    ext = np.eye(4)
    ext[2, 3] = SENSOR_HEIGHT_M
    for seq in sequences:
        sensor = "front" if seq % 2 == 0 else "rear_down"
        kitti.write_sequence_meta(root, seq, sensor, META, ext, run=seq, split="train", height=h, width=w)
        for i in range(frames):
            xyz, refl, labels = synthetic_scan(seq * 100 + i, h, w)
            kitti.write_scan(root, seq, i, xyz, refl, labels)
    seqs = list(sequences)
    kitti.write_dataset_yaml(root, {"train": seqs[:1], "valid": seqs[1:2], "test": seqs[2:]})
    return root
