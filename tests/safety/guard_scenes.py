"""Ray-cast Frames for the geometric guard's tests: an OS0-128-like sensor (128 beams over +-45 deg,
`columns` azimuths) on a mount, a ground that may be pitched, sloped or end at a dock edge, and boxes.

Own geometry, independent of services/safety/guard.py: analytic ray/plane and ray/box (slab) hits.
Returns what a Frame carries: xyz float32 3 x H x W in the vehicle frame, valid uint8 H x W.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.safety.config import GuardMount, GuardSettings

Box = tuple[float, float, float, float, float, float]  # x0, x1, y0, y1, z0, z1 (vehicle frame)
FRONT_XYZ = (1.3, 0.0, 2.3)
REAR_XYZ = (-0.7, 0.0, 2.3)
# the truck (body, mast, forks) as the renderer sees it, and the self mask: the same boxes grown 0.1 m
TRUCK: list[Box] = [
    (-0.8, 1.2, -0.6, 0.6, 0.0, 2.1),
    (1.2, 1.45, -0.45, 0.45, 0.0, 2.0),
    (1.45, 2.7, -0.45, 0.45, 0.0, 0.15),
]
SELF_MASK: list[Box] = [
    (b[0] - 0.1, b[1] + 0.1, b[2] - 0.1, b[3] + 0.1, b[4] - 0.1, b[5] + 0.1) for b in TRUCK
]
FRONT_MOUNT = GuardMount(
    origin_xy_m=(1.3, 0.0), self_mask=SELF_MASK, ground_range_m=(3.0, 8.0), ground_azimuth_deg=(-70, 70)
)
REAR_MOUNT = GuardMount(
    origin_xy_m=(-0.7, 0.0), self_mask=SELF_MASK, ground_range_m=(1.5, 8.0), ground_azimuth_deg=(120, 240)
)
SETTINGS = GuardSettings()


@dataclass
class Scene:
    pitch_rad: float = 0.0  # truck pitch, + = nose down: the ground rises ahead in the vehicle frame
    slope: float = 0.0  # the yard's own rise per metre along +x beyond ramp_x_m
    ramp_x_m: float = 0.0
    edge_x_m: float | None = None  # the ground ends here (a dock edge) and continues 1.2 m lower
    boxes: list[Box] = field(default_factory=list)
    max_range_m: float = 30.0


def _pieces(scene: Scene) -> list[tuple[float, float, float, float]]:
    """The ground as planes z = a x + c, each on lo < x <= hi."""
    k = math.tan(scene.pitch_rad)
    cuts = sorted(
        {-math.inf, math.inf, scene.ramp_x_m, *([scene.edge_x_m] if scene.edge_x_m is not None else [])}
    )
    out = []
    for lo, hi in zip(cuts, cuts[1:], strict=False):
        mid = (max(lo, -1e3) + min(hi, 1e3)) / 2
        a, c = k, 0.0
        if mid > scene.ramp_x_m:
            a, c = k + scene.slope, -scene.slope * scene.ramp_x_m
        if scene.edge_x_m is not None and mid > scene.edge_x_m:
            c -= 1.2
        out.append((a, c, lo, hi))
    return out


def _cast_ground(o: np.ndarray, d: np.ndarray, scene: Scene) -> np.ndarray:
    t = np.full(len(o), np.inf)
    for a, c, lo, hi in _pieces(scene):
        with np.errstate(divide="ignore", invalid="ignore"):
            tp = (a * o[:, 0] + c - o[:, 2]) / (d[:, 2] - a * d[:, 0])
        x = o[:, 0] + tp * d[:, 0]
        ok = (tp > 0) & (x > lo) & (x <= hi)
        t = np.where(ok, np.minimum(t, tp), t)
    return t


def _cast_box(o: np.ndarray, d: np.ndarray, box: Box) -> np.ndarray:
    lo, hi = np.array(box[0::2]), np.array(box[1::2])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    near = np.nanmax(np.minimum(t1, t2), axis=1)
    far = np.nanmin(np.maximum(t1, t2), axis=1)
    return np.where((far >= near) & (far > 0), np.maximum(near, 0.0), np.inf)


def rays(xyz: tuple[float, float, float], rpy_deg=(0.0, 0.0, 0.0), columns: int = 512):
    """Origins and unit directions (H*W x 3, vehicle frame), rows top to bottom, columns by azimuth."""
    el = np.radians(np.linspace(45.0, -45.0, 128))
    az = np.linspace(math.pi, -math.pi, columns, endpoint=False)
    e, a = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)
    r, p, y = np.radians(rpy_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    d = d @ (rz @ ry @ rx).T
    return np.tile(np.array(xyz, float), (len(d), 1)), d, (128, columns)


def render(scene: Scene, xyz=FRONT_XYZ, rpy_deg=(0.0, 0.0, 0.0), columns: int = 512):
    o, d, (h, w) = rays(xyz, rpy_deg, columns)
    t = _cast_ground(o, d, scene)
    for box in [*scene.boxes, *TRUCK]:
        t = np.minimum(t, _cast_box(o, d, box))
    valid = np.isfinite(t) & (t <= scene.max_range_m)
    p = o + np.where(valid, t, 0.0)[:, None] * d
    p[~valid] = 0.0
    return np.ascontiguousarray(p.T.reshape(3, h, w).astype(np.float32)), valid.reshape(h, w).astype(np.uint8)


def render_rear(scene: Scene, columns: int = 512):
    return render(scene, REAR_XYZ, (0.0, 35.0, 180.0), columns)
