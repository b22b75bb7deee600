"""Ray casting against yard primitives: embree (embreex) on triangles, or exact numpy as a fallback.

Both casters answer `cast(origins, directions) -> Hits` (distance, primitive index, unit normal). The
embree caster builds its BVH once per primitive set (the static yard once; the few moving actors per
frame, cast only with the rays of their azimuth sectors). The numpy caster intersects each primitive
analytically with the rays of its azimuth sector. The ground plane z = 0 is `cast_ground`, shared.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.ingest.sim.prims import Prim, intersect, tessellate

CULL_MARGIN_M = 0.1  # beam origins spread about 27 mm around the sensor centre; a generous margin


@dataclass
class Hits:
    t_m: np.ndarray  # (N,) float64, inf = miss
    prim: np.ndarray  # (N,) int32, -1 = miss
    normal: np.ndarray  # (N, 3) float32 unit (sign arbitrary)

    @classmethod
    def empty(cls, n: int) -> Hits:
        return cls(np.full(n, np.inf), np.full(n, -1, np.int32), np.zeros((n, 3), np.float32))

    def take_nearer(self, other: Hits, idx: np.ndarray | None = None, offset: int = 0) -> np.ndarray:
        """Keep the other's hits (for rays idx, primitive ids shifted by offset) where they are nearer."""
        idx = np.arange(len(self.t_m)) if idx is None else idx
        better = other.t_m < self.t_m[idx]
        sel = idx[better]
        self.t_m[sel] = other.t_m[better]
        self.prim[sel] = other.prim[better] + offset
        self.normal[sel] = other.normal[better]
        return sel


def cast_ground(origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Distance to the plane z = 0 (inf for rays that do not go down to it)."""
    dz = directions[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -origins[:, 2] / dz
    return np.where((dz < -1e-9) & (t > 0), t, np.inf)


def sector_rays(
    spheres: list[tuple[np.ndarray, float]], centre: np.ndarray, az_sorted, order, yaw=0.0
) -> list:
    """For each bounding sphere, the ray indices whose azimuth can reach it (None: all rays).

    az_sorted are the rays' azimuths before a turn by yaw (so the window is shifted back by yaw).
    """
    out = []
    for c, r in spheres:
        v = c[:2] - centre[:2]
        dist = math.hypot(v[0], v[1])
        reach = r + CULL_MARGIN_M
        if dist <= reach * 1.05:
            out.append(None)
            continue
        a0, half = math.atan2(v[1], v[0]) - yaw, math.asin(reach / dist)
        a0 = (a0 + math.pi) % (2 * math.pi) - math.pi
        out.append(_azimuth_window(az_sorted, order, a0 - half, a0 + half))
    return out


def _azimuth_window(az_sorted, order, lo, hi) -> np.ndarray:
    pieces = []
    for a, b in ((lo, hi), (lo - 2 * math.pi, hi - 2 * math.pi), (lo + 2 * math.pi, hi + 2 * math.pi)):
        if b < -math.pi or a > math.pi:
            continue
        i0, i1 = np.searchsorted(az_sorted, [a, b])
        if i1 > i0:
            pieces.append(order[i0:i1])
    return np.concatenate(pieces) if pieces else np.zeros(0, np.int64)


class RayAzimuths:
    """Azimuths of a ray set, sorted once, for sector culling; `turned` reuses them after a yaw."""

    def __init__(self, origins: np.ndarray, directions: np.ndarray) -> None:
        az = np.arctan2(directions[:, 1], directions[:, 0]).astype(np.float64)
        self.order = np.argsort(az, kind="stable")
        self.az_sorted = az[self.order]
        self.centre = origins.mean(0).astype(np.float64)
        self.yaw = 0.0

    def turned(self, yaw_rad: float, centre: np.ndarray) -> RayAzimuths:
        """The same rays after the truck turned by yaw_rad and moved (centre: their new mean origin)."""
        out = object.__new__(RayAzimuths)
        out.order, out.az_sorted = self.order, self.az_sorted
        out.centre, out.yaw = np.asarray(centre, np.float64), self.yaw + yaw_rad
        return out

    def window(self, spheres: list[tuple[np.ndarray, float]]) -> list:
        return sector_rays(spheres, self.centre, self.az_sorted, self.order, self.yaw)


class NumpyCaster:
    """Exact analytic intersection, primitive by primitive (nearest first), over the rays that can reach
    each one: its azimuth sector, then its bounding cone, and only rays not already stopped nearer."""

    def __init__(self, prims: list[Prim]) -> None:
        self.prims = prims
        self.spheres = [p.bounding_sphere() for p in prims]

    def cast(self, origins, directions, azimuths: RayAzimuths | None = None, tmax=None) -> Hits:
        hits = Hits.empty(len(origins))
        if tmax is not None:
            hits.t_m[:] = tmax  # misses keep prim -1 whatever t_m says; reset below
        if self.prims:
            # float64 throughout: mixed float32/float64 matrix products take numpy's slow path
            origins, directions = np.asarray(origins, np.float64), np.asarray(directions, np.float64)
            azimuths = azimuths or RayAzimuths(origins, directions)
            windows = azimuths.window(self.spheres)
            dist = [float(np.linalg.norm(c - azimuths.centre)) for c, _ in self.spheres]
            for i in np.argsort(dist, kind="stable"):
                self._one(int(i), windows[i], origins, directions, hits, azimuths.centre)
        hits.t_m[hits.prim < 0] = np.inf
        return hits

    def _one(self, i: int, idx, origins, directions, hits: Hits, centre: np.ndarray) -> None:
        c, r = self.spheres[i]
        idx = np.arange(len(origins)) if idx is None else idx
        w = c - centre
        reach = r + CULL_MARGIN_M
        proj = directions[idx] @ w
        perp2 = float(w @ w) - proj * proj
        # within the bounding cone, and the sphere's near side not behind a nearer hit
        keep = (perp2 <= reach * reach) & (proj > -reach) & (hits.t_m[idx] > proj - reach)
        idx = idx[keep]
        if idx.size == 0:
            return
        t, n = intersect(self.prims[i], origins[idx], directions[idx])
        better = t < hits.t_m[idx]
        sel = idx[better]
        hits.t_m[sel] = t[better]
        hits.prim[sel] = i
        hits.normal[sel] = n[better]


class EmbreeCaster:
    """Triangle BVH of the primitives (built once), intersected with embree through embreex."""

    def __init__(self, prims: list[Prim]) -> None:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.prims = prims
        tris, self.owner = tessellate(prims)
        self.scene = None
        if len(tris):
            n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
            norm = np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            self.tri_normal = (n / norm).astype(np.float32)
            self.scene = rtcore_scene.EmbreeScene()
            TriangleMesh(self.scene, tris.astype(np.float32))

    def cast(self, origins, directions, azimuths: RayAzimuths | None = None, tmax=None) -> Hits:
        """Hits nearer than tmax (per ray; embree stops each ray's search there, which saves time)."""
        hits = Hits.empty(len(origins))
        if self.scene is None or not len(origins):
            return hits
        dists = None if tmax is None else np.minimum(tmax, 1e30).astype(np.float32)
        res = self.scene.run(
            np.ascontiguousarray(origins, np.float32),
            np.ascontiguousarray(directions, np.float32),
            dists=dists,
            output=1,
        )
        tri = res["primID"]
        hit = res["geomID"] >= 0
        hits.t_m[hit] = res["tfar"][hit]
        hits.prim[hit] = self.owner[tri[hit]]
        hits.normal[hit] = self.tri_normal[tri[hit]]
        return hits


def make_caster(backend: str, prims: list[Prim]):
    if backend == "embree":
        return EmbreeCaster(prims)
    if backend == "numpy":
        return NumpyCaster(prims)
    raise ValueError(f"unknown ray-casting backend {backend!r} (embree or numpy)")


def actor_sphere(prims: list[Prim]) -> tuple[np.ndarray, float]:
    """One bounding sphere around a group of primitives (an actor)."""
    spheres = [p.bounding_sphere() for p in prims]
    centre = np.mean([c for c, _ in spheres], 0)
    return centre, max(float(np.linalg.norm(c - centre)) + r for c, r in spheres)
