"""Scene primitives of the yard simulator: oriented boxes and cylinders with a class, instance and material.

Both ray casters read these: the embree caster tessellates them into triangles, the numpy caster
intersects them analytically (exact). The ground is not a primitive: it is the plane z = 0 with a
material raster (asphalt, gravel, painted markings), intersected analytically by both casters.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

EPS_M = 1e-6


@dataclass(frozen=True)
class Material:
    albedo: float  # diffuse NIR reflectance 0..1 (reflectivity ~ 100 x albedo)
    retro: int = 0  # 0: diffuse; 101..255: retroreflective (paint, vest tape) reflectivity value
    leafy: bool = False  # foliage: returns from inside the crown, many dropouts


@dataclass(frozen=True, eq=False)
class Prim:
    """A box (half extents hx, hy, hz) or cylinder (radius, -, half height; axis = local z), centred on
    its local origin. `pose` is local -> yard (4x4)."""

    kind: str  # "box" | "cyl"
    pose: np.ndarray = field(repr=False)
    half: tuple[float, float, float]
    cls: int
    inst: int
    material: Material

    def moved(self, transform: np.ndarray) -> Prim:
        return Prim(self.kind, transform @ self.pose, self.half, self.cls, self.inst, self.material)

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        if self.kind == "box":
            return self.pose[:3, 3], float(np.linalg.norm(self.half))
        return self.pose[:3, 3], float(math.hypot(self.half[0], self.half[2]))


def pose(x: float, y: float, z: float, yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """4x4 from a position and yaw/pitch/roll in radians (R = Rz Ry Rx)."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    # R = Rz(yaw) Ry(pitch) Rx(roll), written out
    out = np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr, x],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr, y],
            [-sp, cp * sr, cp * cr, z],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    return out


def box(x, y, z0, sx, sy, sz, cls, inst, mat, yaw=0.0) -> Prim:
    """A box standing on height z0 with full sizes sx, sy, sz, rotated by yaw about its centre."""
    return Prim("box", pose(x, y, z0 + sz / 2, yaw), (sx / 2, sy / 2, sz / 2), cls, inst, mat)


def cyl(x, y, z0, r, h, cls, inst, mat) -> Prim:
    """An upright cylinder standing on height z0."""
    return Prim("cyl", pose(x, y, z0 + h / 2), (r, r, h / 2), cls, inst, mat)


def frame_along(a, b) -> np.ndarray:
    """4x4 centred between points a and b whose local z axis points from a to b."""
    ax, ay, az = (float(v) for v in a)
    bx, by, bz = (float(v) for v in b)
    zx, zy, zz = bx - ax, by - ay, bz - az
    n = math.sqrt(zx * zx + zy * zy + zz * zz) or 1e-9
    zx, zy, zz = zx / n, zy / n, zz / n
    # x = helper x z, with a helper axis not along z (plain floats: this runs for every limb, every frame)
    hx, hy, hz = (1.0, 0.0, 0.0) if abs(zx) < 0.9 else (0.0, 1.0, 0.0)
    xx, xy, xz = hy * zz - hz * zy, hz * zx - hx * zz, hx * zy - hy * zx
    m = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / m, xy / m, xz / m
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    return np.array(
        [
            [xx, yx, zx, (ax + bx) / 2],
            [xy, yy, zy, (ay + by) / 2],
            [xz, yz, zz, (az + bz) / 2],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def segment(a, b, radius: float, cls: int, inst: int, mat: Material) -> Prim:
    """A cylinder of the given radius from point a to point b (limbs, branches, wires, rails)."""
    length = math.dist(tuple(float(v) for v in a), tuple(float(v) for v in b))
    return Prim("cyl", frame_along(a, b), (radius, radius, max(length, 1e-3) / 2), cls, inst, mat)


def oriented_box(p: np.ndarray, sx: float, sy: float, sz: float, cls: int, inst: int, mat: Material) -> Prim:
    """A box of full sizes sx, sy, sz centred on the pose p (4x4)."""
    return Prim("box", p, (sx / 2, sy / 2, sz / 2), cls, inst, mat)


# ---------------------------------------------------------------- tessellation (embree)

_BOX_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
_BOX_FACES = np.array(
    [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
     [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
)  # fmt: skip


def segments_for(radius_m: float) -> int:
    """Polygon sides for a cylinder: chord error r (1 - cos(pi/n)) stays below about 2 mm."""
    return int(np.clip(math.ceil(math.pi / math.acos(max(1.0 - 0.002 / max(radius_m, 1e-3), 0.5))), 12, 64))


def _local_triangles(p: Prim) -> np.ndarray:
    return _shape_triangles(p.kind, tuple(float(v) for v in p.half))


@functools.lru_cache(maxsize=4096)
def _shape_triangles(kind: str, half: tuple[float, float, float]) -> np.ndarray:
    """Triangles of a primitive in its own frame; cached, as moving actors reuse their shapes."""
    if kind == "box":
        return (_BOX_CORNERS * np.array(half))[_BOX_FACES]
    r, _, hh = half
    n = segments_for(r)
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([r * np.cos(a), r * np.sin(a)], 1)
    nxt = np.roll(ring, -1, 0)
    lo, hi = np.full((n, 1), -hh), np.full((n, 1), hh)
    b0, b1 = np.hstack([ring, lo]), np.hstack([nxt, lo])
    t0, t1 = np.hstack([ring, hi]), np.hstack([nxt, hi])
    cb, ct = np.zeros((n, 3)) + [0, 0, -hh], np.zeros((n, 3)) + [0, 0, hh]
    return np.concatenate([np.stack(s, 1) for s in ((b0, b1, t1), (b0, t1, t0), (cb, b1, b0), (ct, t0, t1))])


def tessellate(prims: list[Prim]) -> tuple[np.ndarray, np.ndarray]:
    """Triangles (T, 3, 3) in the yard frame and the index of the primitive each came from."""
    if not prims:
        return np.zeros((0, 3, 3)), np.zeros(0, np.int32)
    tris, owner = [], []
    for i, p in enumerate(prims):
        local = _local_triangles(p)
        tris.append(local @ p.pose[:3, :3].T + p.pose[:3, 3])
        owner.append(np.full(len(local), i, np.int32))
    return np.concatenate(tris), np.concatenate(owner)


# ---------------------------------------------------------------- analytic intersection (numpy)


def _to_local(p: Prim, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rot, c = p.pose[:3, :3], p.pose[:3, 3]
    return (o - c) @ rot, d @ rot


def _hit_box(half, lo, ld):
    h = np.asarray(half)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / ld
        t1, t2 = (-h - lo) * inv, (h - lo) * inv
    # fmin/fmax skip the NaN of a ray parallel to a slab face (0 * inf)
    tnear, tfar = np.fmin(t1, t2), np.fmax(t1, t2)
    t_in, t_out = np.fmax.reduce(tnear, axis=1), np.fmin.reduce(tfar, axis=1)
    ok = (t_in <= t_out) & (t_in > EPS_M)
    n = np.zeros_like(lo)
    rows = np.flatnonzero(ok)
    axis = tnear[rows].argmax(1)
    n[rows, axis] = -np.sign(ld[rows, axis])
    return np.where(ok, t_in, np.inf), n


def _hit_cyl(half, lo, ld):
    r, _, hh = half
    a = ld[:, 0] ** 2 + ld[:, 1] ** 2
    b = 2 * (lo[:, 0] * ld[:, 0] + lo[:, 1] * ld[:, 1])
    c = lo[:, 0] ** 2 + lo[:, 1] ** 2 - r * r
    disc = b * b - 4 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        zs = lo[:, 2] + ts * ld[:, 2]
        side_ok = (disc >= 0) & (a > 1e-12) & (ts > EPS_M) & (np.abs(zs) <= hh)
        t_side = np.where(side_ok, ts, np.inf)
        sgn = -np.sign(ld[:, 2])  # the cap facing the ray
        tc = (sgn * hh - lo[:, 2]) / ld[:, 2]
        xc, yc = lo[:, 0] + tc * ld[:, 0], lo[:, 1] + tc * ld[:, 1]
    cap_ok = np.isfinite(tc) & (tc > EPS_M) & (xc * xc + yc * yc <= r * r)
    t_cap = np.where(cap_ok, tc, np.inf)
    use_cap = t_cap < t_side
    t = np.minimum(t_side, t_cap)
    hit = lo + np.where(np.isfinite(t), t, 0)[:, None] * ld
    n = np.stack([hit[:, 0] / r, hit[:, 1] / r, np.zeros(len(t))], 1)
    n[use_cap] = 0.0
    n[use_cap, 2] = sgn[use_cap]
    return t, n


def intersect(p: Prim, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance along each ray to the primitive (inf: miss) and the yard-frame surface normal."""
    lo, ld = _to_local(p, o, d)
    t, n_local = (_hit_box if p.kind == "box" else _hit_cyl)(p.half, lo, ld)
    return t, n_local @ p.pose[:3, :3].T
