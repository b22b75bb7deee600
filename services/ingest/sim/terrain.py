"""The yard's ground: a material raster (5 cm) over a gently uneven height field (20 cm nodes).

The ground is not a primitive: both casters bound their search by the plane z = 0 (raycast.cast_ground)
and `GroundMap.refine` moves the rays that end there onto the terrain. Heights are small (gentle
undulation of a few cm, potholes a few cm deep), so one fixed-point step from the plane hit is enough;
steep terrain (ramps, loading docks, embankments) is made of primitives.
On top of the heights, each material has a surface texture (gravel stones, grass blades) that moves its
hits by up to a few cm, taken from a hash of the 5 cm cell so the same spot always reads the same.
Materials carry a class (driveable_ground, other_ground, lane_marking) and an albedo drawn from
calibration.yaml; rain wets the whole ground (darker: fewer returns at grazing incidence).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from forksense.contracts.classes import class_id
from services.ingest.sim.materials import albedo_range, calibration

GROUND_RES_M = 0.05
HEIGHT_RES_M = 0.2


@dataclass(frozen=True)
class GroundMaterial:
    name: str
    cls: int
    kind: str  # calibration.yaml material (albedo range)
    texture: str  # calibration.yaml range_noise.ground_texture_m entry
    retro: bool = False  # retroreflective beads (reflectivity 101-150)


GROUND_MATERIALS: tuple[GroundMaterial, ...] = (
    GroundMaterial("asphalt", class_id("driveable_ground"), "asphalt", "asphalt"),
    GroundMaterial("asphalt_patch", class_id("driveable_ground"), "asphalt_patch", "asphalt"),
    GroundMaterial("gravel", class_id("other_ground"), "gravel", "gravel"),
    GroundMaterial("grass", class_id("other_ground"), "grass", "grass"),
    GroundMaterial("paint_white", class_id("lane_marking"), "paint", "paint"),
    GroundMaterial("paint_yellow", class_id("lane_marking"), "paint", "paint"),
    GroundMaterial("concrete", class_id("driveable_ground"), "concrete", "concrete"),
    GroundMaterial("paint_beaded", class_id("lane_marking"), "paint", "paint", retro=True),
    GroundMaterial("puddle", class_id("driveable_ground"), "glass", "paint"),  # wet: specular, dark
)
MAT = {m.name: i for i, m in enumerate(GROUND_MATERIALS)}


class GroundMap:
    """Material per 5 cm cell and height per 20 cm node; outside the rasters the ground is flat gravel."""

    def __init__(self, size_m: tuple[float, float], rng: np.random.Generator, margin_m: float = 60.0) -> None:
        self.x0 = -size_m[0] / 2 - margin_m
        self.y0 = -size_m[1] / 2 - margin_m
        ext = (size_m[0] + 2 * margin_m, size_m[1] + 2 * margin_m)
        nx, ny = (int(math.ceil(e / GROUND_RES_M)) for e in ext)
        self.grid = np.full((ny, nx), MAT["gravel"], np.uint8)
        self.cls = np.array([m.cls for m in GROUND_MATERIALS], np.uint8)
        self.albedo = np.array([rng.uniform(*albedo_range(m.kind)) for m in GROUND_MATERIALS], np.float32)
        retro = calibration()["retro"]["paint"]
        self.retro = np.array([rng.uniform(*retro) if m.retro else 0 for m in GROUND_MATERIALS], np.float32)
        tex = calibration()["range_noise"]["ground_texture_m"]
        self.texture = np.array([tex[m.texture] for m in GROUND_MATERIALS], np.float32)
        self.grass = np.array([m.name == "grass" for m in GROUND_MATERIALS])
        hx, hy = (int(math.ceil(e / HEIGHT_RES_M)) + 2 for e in ext)
        self.heights = np.zeros((hy, hx), np.float32)
        self._slopes: tuple[np.ndarray, np.ndarray] | None = None

    def fill(self, material: str, x0: float, x1: float, y0: float, y1: float) -> None:
        """Paint an axis-aligned rectangle."""
        i0, i1 = (int(round((v - self.x0) / GROUND_RES_M)) for v in (min(x0, x1), max(x0, x1)))
        j0, j1 = (int(round((v - self.y0) / GROUND_RES_M)) for v in (min(y0, y1), max(y0, y1)))
        self.grid[max(j0, 0) : max(j1, 0), max(i0, 0) : max(i1, 0)] = MAT[material]

    def wet(self, factor: float) -> None:
        """Rain: every ground material darker (water film: more specular, less diffuse return)."""
        self.albedo = (self.albedo * np.float32(factor)).astype(np.float32)

    def lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        i = np.floor((x - self.x0) / GROUND_RES_M).astype(np.int64)
        j = np.floor((y - self.y0) / GROUND_RES_M).astype(np.int64)
        inside = (i >= 0) & (j >= 0) & (i < self.grid.shape[1]) & (j < self.grid.shape[0])
        out = np.full(x.shape, MAT["gravel"], np.uint8)
        out[inside] = self.grid[j[inside], i[inside]]
        return out

    # ------------------------------------------------------------ heights

    def add_heights(self, fn, window: tuple[float, float, float, float] | None = None) -> None:
        """heights += fn(x, y) over every height node (x, y in the yard frame), or over the nodes of a
        window (x0, x1, y0, y1) only, where fn is 0 outside it."""
        ny, nx = self.heights.shape
        i0, i1, j0, j1 = 0, nx, 0, ny
        if window is not None:
            wx0, wx1, wy0, wy1 = window
            i0, i1 = (int(np.clip((v - self.x0) / HEIGHT_RES_M + k, 0, nx)) for v, k in ((wx0, 0), (wx1, 2)))
            j0, j1 = (int(np.clip((v - self.y0) / HEIGHT_RES_M + k, 0, ny)) for v, k in ((wy0, 0), (wy1, 2)))
        x = self.x0 + HEIGHT_RES_M * np.arange(i0, i1, dtype=np.float32)
        y = self.y0 + HEIGHT_RES_M * np.arange(j0, j1, dtype=np.float32)
        self.heights[j0:j1, i0:i1] += np.asarray(fn(x[None, :], y[:, None]), np.float32)
        self._slopes = None

    def height(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Height and its x / y slopes at yard points, from the nearest 20 cm node (steps of a few mm on
        these gentle heights; nearest is half the cost of bilinear, and this runs for every ground hit)."""
        if self._slopes is None:
            gy, gx = np.gradient(self.heights, HEIGHT_RES_M)
            self._slopes = (gx.astype(np.float32).reshape(-1), gy.astype(np.float32).reshape(-1))
        ny, nx = self.heights.shape
        i = np.clip(np.rint((x - self.x0) / HEIGHT_RES_M), 0, nx - 1).astype(np.int64)
        j = np.clip(np.rint((y - self.y0) / HEIGHT_RES_M), 0, ny - 1).astype(np.int64)
        k = j * nx + i
        return self.heights.reshape(-1)[k], self._slopes[0][k], self._slopes[1][k]

    def texture_at(self, x: np.ndarray, y: np.ndarray, mat: np.ndarray) -> np.ndarray:
        """Surface texture height of the 5 cm cell (hash noise): +-amplitude, grass blades 0..amplitude."""
        i = np.floor((x - self.x0) / GROUND_RES_M).astype(np.int64)
        j = np.floor((y - self.y0) / GROUND_RES_M).astype(np.int64)
        h = (i * 73856093) ^ (j * 19349663)
        h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFF
        u = h.astype(np.float32) / np.float32(65535.0)
        amp = self.texture[mat]
        return np.where(self.grass[mat], u * amp, (2 * u - 1) * amp)

    def refine(self, origins: np.ndarray, directions: np.ndarray, t_plane: np.ndarray):
        """Hits on the uneven ground of rays that met the plane z = 0 at t_plane (nothing nearer): the
        distance after one fixed-point step on the height field plus the texture, the normal and the
        material index of each."""
        ox, oy, oz = (np.ascontiguousarray(origins[:, k]) for k in range(3))
        dx, dy, dz = (np.ascontiguousarray(directions[:, k]) for k in range(3))
        h, hx, hy = self.height(ox + t_plane * dx, oy + t_plane * dy)
        t = np.maximum((h - oz) / dz, np.float32(0.0)).astype(np.float32)
        px, py = ox + t * dx, oy + t * dy
        mat = self.lookup(px, py)
        # a raised texture (a grass blade, a stone) is met earlier along the ray
        t -= self.texture_at(px, py, mat) / np.maximum(-dz, np.float32(0.05))
        normal = np.empty((len(t), 3), np.float32)
        inv = np.float32(1.0) / np.sqrt(hx * hx + hy * hy + np.float32(1.0))
        normal[:, 0], normal[:, 1], normal[:, 2] = -hx * inv, -hy * inv, inv
        return t, normal, mat


def undulation(rng: np.random.Generator, amplitude_m: float = 0.03):
    """A smooth random height field: three plane waves of 6-25 m wavelength, within +-amplitude."""
    waves = [(rng.uniform(0, 2 * math.pi), rng.uniform(6, 25), rng.uniform(0, 2 * math.pi)) for _ in range(3)]

    def fn(x, y):
        out = 0.0
        for ang, wl, ph in waves:
            out = out + np.sin((x * math.cos(ang) + y * math.sin(ang)) * 2 * math.pi / wl + ph)
        return out * (amplitude_m / 3)

    return fn


def pothole(cx: float, cy: float, radius_m: float, depth_m: float):
    """A round dip with a smooth rim (cosine profile)."""

    def fn(x, y):
        r = np.hypot(x - cx, y - cy) / radius_m
        return np.where(r < 1, -depth_m * 0.5 * (1 + np.cos(np.pi * np.minimum(r, 1))), 0.0)

    return fn
