"""YardSimulator: labelled synthetic OS0 scans of a procedural yard, for any truck pose and time.

    sim = YardSimulator(SimConfig(), seed=3, scenario=load_scenario("deploy/scenarios/default.yaml"))
    scan = sim.render("front", truck_pose=(x_m, y_m, yaw_rad), t_s=1.2)  # -> RawScan (staggered)

A frame is: rays of the sensor (XYZLut, staggered) moved by the mount pose and the truck pose; the
static yard's BVH (built once) and the moving actors at t (built per frame, cast only with the rays of
their azimuth sectors) and the ground plane; the truck's own body masked; the return model. The
per-pixel class and instance ids are those of the surface the ray hit (0 where there is no return).
Deterministic: the same (seed, sensor, t_s, pose) gives the same scan, whatever the call order.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from forksense.lidar.mounts import DEFAULT_MOUNTS_FILE, Mount, load_mounts
from forksense.lidar.scan import RawScan
from forksense.scenario import Scenario, YardSpec
from services.ingest.sim.prims import Prim, box
from services.ingest.sim.raycast import (
    Hits,
    NumpyCaster,
    RayAzimuths,
    actor_sphere,
    cast_ground,
    make_caster,
)
from services.ingest.sim.returns import SurfaceSamples, detect
from services.ingest.sim.sensor import (
    SensorRays,
    load_metadata,
    nominal_metadata,
    pose2d_transform,
    sensor_rays,
)
from services.ingest.sim.yard import Yard, build_yard

FRAME_PERIOD_NS = 100_000_000  # 10 Hz


class MountSpec(Mount):
    """Where a sensor sits on the truck (sensor -> vehicle, ISO 8855: origin rear axle centre)."""

    sensor_id: str


def default_mounts(path: str | Path = DEFAULT_MOUNTS_FILE) -> tuple[MountSpec, ...]:
    """The sensors of the mounts file (deploy/config/mounts.yaml), in its order."""
    return tuple(MountSpec(sensor_id=s, **m.model_dump()) for s, m in load_mounts(path).items())


class SimConfig(BaseModel):
    """Simulator settings; a smaller resolution (e.g. 32 x 512) keeps tests fast."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    columns: Literal[512, 1024, 2048] = 2048
    rows: Literal[32, 64, 128] = 128
    metadata_path: str | None = None  # a real Ouster metadata JSON instead of the nominal OS0
    sensors: tuple[MountSpec, ...] = Field(default_factory=default_mounts)
    backend: Literal["embree", "numpy"] = "embree"
    noise: bool = True  # False: noise-free ranges, no dropouts (geometry checks)
    # The truck's own body (vehicle frame boxes: x0, x1, half width, height): its returns are masked.
    # Overhead guard and body, mast, forks: the sensors sit 0.2-0.3 m above them on brackets.
    ego_boxes_m: tuple[tuple[float, float, float, float], ...] = (
        (-0.8, 1.2, 0.6, 2.1),
        (1.2, 1.45, 0.45, 2.0),
        (1.45, 2.7, 0.45, 0.15),
    )
    stamp0_ns: int = Field(default=1_800_000_000_000_000_000, ge=0)


@dataclass
class _Sensor:
    index: int
    mount: MountSpec
    extrinsics: np.ndarray
    rays: SensorRays
    metadata_json: str
    live: np.ndarray  # flat pixel index of the rays that do not end on the truck's own body
    origin_v: np.ndarray  # (3, L) float32 beam origins of the live rays, vehicle frame (planar: fast)
    direction_v: np.ndarray  # (3, L) float32 unit directions of the live rays, vehicle frame
    azimuths_v: RayAzimuths
    centre_v: np.ndarray  # mean beam origin in the vehicle frame (float64)


class YardSimulator:
    """Renders labelled scans of one yard (scenario) for each configured sensor."""

    def __init__(self, config: SimConfig, seed: int, scenario: Scenario | None = None) -> None:
        self.config, self.seed = config, seed
        self.scenario = scenario or Scenario(name=f"procedural-{seed}", yard=YardSpec(seed=seed))
        self.yard: Yard = build_yard(self.scenario)
        # One metadata per sensor (distinct serial numbers); the same beam table, so the same rays.
        self.metadata = {m.sensor_id: _metadata(config, i) for i, m in enumerate(config.sensors)}
        rays = sensor_rays(next(iter(self.metadata.values())))
        self.sensors = {m.sensor_id: self._sensor(i, m, rays) for i, m in enumerate(config.sensors)}
        self.static_caster = make_caster(config.backend, self.yard.static)

    def _sensor(self, index: int, mount: MountSpec, rays: SensorRays) -> _Sensor:
        ext = mount.transform()
        o, d = rays.in_frame(ext)
        ego = [
            box((x0 + x1) / 2, 0, 0, x1 - x0, 2 * hw, h, 0, 0, None)
            for x0, x1, hw, h in self.config.ego_boxes_m
        ]
        # Rays that end on the truck's own body never give a return: they are not cast at all.
        live = np.flatnonzero(~np.isfinite(NumpyCaster(ego).cast(o, d).t_m))
        o32, d32 = o[live].astype(np.float32), d[live].astype(np.float32)
        # Sorted once in the vehicle frame: a truck yaw only shifts every azimuth by the same angle.
        az = RayAzimuths(o32, d32)
        meta = self.metadata[mount.sensor_id]
        planar = (np.ascontiguousarray(o32.T), np.ascontiguousarray(d32.T))
        return _Sensor(index, mount, ext, rays, meta, live, planar[0], planar[1], az, o.mean(0))

    @property
    def sensor_ids(self) -> list[str]:
        return list(self.sensors)

    def truck_pose_at(self, t_s: float) -> tuple[float, float, float]:
        """The planned pose: along the route at the planned speed."""
        route = self.yard.route
        return route.pose_at(route.planned_speed_mps * t_s)

    def sensor_to_yard(self, sensor_id: str, truck_pose: tuple[float, float, float]) -> np.ndarray:
        return pose2d_transform(*truck_pose) @ self.sensors[sensor_id].extrinsics

    def render(
        self, sensor_id: str, truck_pose: tuple[float, float, float] | None = None, t_s: float = 0.0
    ) -> RawScan:
        """One labelled frame of a sensor; truck_pose (x_m, y_m, yaw_rad) defaults to the route's."""
        sensor = self.sensors[sensor_id]
        pose = self.truck_pose_at(t_s) if truck_pose is None else truck_pose
        origins, directions = _to_yard(sensor.origin_v, pose, True), _to_yard(sensor.direction_v, pose, False)
        centre = pose2d_transform(*pose)[:3, :3] @ sensor.centre_v + (pose[0], pose[1], 0.0)
        azimuths = sensor.azimuths_v.turned(pose[2], centre)
        hits, prims = self._cast(origins, directions, azimuths, t_s)
        idx = np.flatnonzero(np.isfinite(hits.t_m))  # the return model runs on rays that hit
        samples, cls, inst = self._surfaces(hits, idx, prims, origins[idx], directions[idx])
        ret = detect(samples, self._rng(sensor.index, t_s) if self.config.noise else None)
        return self._scan(sensor, idx, ret, cls, inst, t_s)

    def _rng(self, sensor_index: int, t_s: float) -> np.random.Generator:
        """Noise depends on (seed, sensor, time) only, so frames can be rendered in any order."""
        return np.random.default_rng([self.seed, sensor_index, int(round(t_s * 1e3)) % (1 << 32)])

    def _cast(self, origins, directions, az: RayAzimuths, t_s) -> tuple[Hits, list[Prim]]:
        """Nearest hit over the ground (prim index -2), the static yard and the actors at t_s.

        The ground goes first: its distance bounds every ray's search in the casters.
        """
        hits = Hits.empty(len(origins))
        hits.t_m = cast_ground(origins, directions)
        hits.prim[np.isfinite(hits.t_m)] = -2
        hits.normal[:, 2] = 1.0
        hits.take_nearer(self.static_caster.cast(origins, directions, az, tmax=hits.t_m))
        prims = list(self.yard.static)
        groups, moving, dyn = self._actors_at(t_s)
        if groups:
            idx = self._actor_rays(az, groups, len(origins))
            if idx.size:
                found = dyn.cast(origins[idx], directions[idx], tmax=hits.t_m[idx])
                hits.take_nearer(found, idx, offset=len(prims))
            prims += moving
        return hits, prims

    def _actors_at(self, t_s: float):
        """The moving actors' primitives and caster at t_s, shared by the sensors of one frame."""
        cached = getattr(self, "_actor_cache", None)
        if cached is None or cached[0] != t_s:
            groups = [a.prims_at(t_s) for a in self.yard.actors]
            moving = [p for g in groups for p in g]
            dyn = make_caster(self.config.backend, moving) if moving else None
            self._actor_cache = cached = (t_s, groups, moving, dyn)
        return cached[1:]

    @staticmethod
    def _actor_rays(az: RayAzimuths, groups: list[list[Prim]], n: int) -> np.ndarray:
        windows = az.window([actor_sphere(g) for g in groups])
        if any(w is None for w in windows):
            return np.arange(n)
        mask = np.zeros(n, bool)
        for w in windows:
            mask[w] = True
        return np.flatnonzero(mask)

    def _surfaces(self, hits: Hits, idx: np.ndarray, prims: list[Prim], origins, directions):
        """Distance, incidence and material of the rays idx (origins/directions already taken)."""
        n, prim, t_m = len(idx), hits.prim[idx], hits.t_m[idx]
        albedo, retro = np.zeros(n, np.float32), np.zeros(n, np.float32)
        leafy = np.zeros(n, bool)
        cls, inst = np.zeros(n, np.uint8), np.zeros(n, np.uint16)
        table = self._materials(prims)
        on_prim = prim >= 0
        k = prim[on_prim]
        albedo[on_prim], retro[on_prim] = table["albedo"][k], table["retro"][k]
        leafy[on_prim], cls[on_prim], inst[on_prim] = table["leafy"][k], table["cls"][k], table["inst"][k]
        on_ground = ~on_prim
        hit_xy = origins[on_ground, :2] + t_m[on_ground, None] * directions[on_ground, :2]
        g = self.yard.ground
        mat = g.lookup(hit_xy[:, 0], hit_xy[:, 1])
        albedo[on_ground], retro[on_ground], cls[on_ground] = g.albedo[mat], g.retro[mat], g.cls[mat]
        cos = np.abs(np.einsum("ij,ij->i", hits.normal[idx], directions))
        return SurfaceSamples(t_m, cos, albedo, retro, leafy), cls, inst

    def _materials(self, prims: list[Prim]) -> dict[str, np.ndarray]:
        """Material arrays by primitive index: the static part is built once."""
        n_static = len(self.yard.static)
        if getattr(self, "_static_table", None) is None:
            self._static_table = _material_table(self.yard.static)
        dyn = _material_table(prims[n_static:])
        return {k: np.concatenate([v[:n_static], dyn[k]]) for k, v in self._static_table.items()}

    def _scan(self, sensor: _Sensor, idx: np.ndarray, ret, cls, inst, t_s: float) -> RawScan:
        h, w = sensor.rays.h, sensor.rays.w
        stamp = self.config.stamp0_ns + int(round(t_s * 1e9))
        keep = sensor.live[idx[ret.valid]]

        def image(values: np.ndarray, dtype) -> np.ndarray:
            out = np.zeros(h * w, dtype)
            out[keep] = values[ret.valid]
            return out.reshape(h, w)

        return RawScan(
            sensor=sensor.mount.sensor_id,
            frame_counter=int(round(t_s * 1e9)) // FRAME_PERIOD_NS,
            stamp_ns=stamp,
            reflectivity=image(ret.reflectivity, np.uint8),
            column_timestamp_ns=stamp + np.arange(w, dtype=np.uint64) * np.uint64(FRAME_PERIOD_NS // w),
            range_mm=image(np.rint(ret.range_m * 1000.0).astype(np.uint32), np.uint32),
            signal=image(ret.signal, np.uint16),
            labels=image(cls, np.uint8),
            instances=image(inst, np.uint16),
        )


def _to_yard(v: np.ndarray, pose: tuple[float, float, float], translate: bool) -> np.ndarray:
    """Planar (3, N) vehicle-frame vectors turned by the truck's yaw (and moved to its position),
    returned as (N, 3) float32 rows for the casters."""
    x, y, yaw = pose
    c, s = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
    px, py = c * v[0] - s * v[1], s * v[0] + c * v[1]
    if translate:
        px += np.float32(x)
        py += np.float32(y)
    return np.stack([px, py, v[2]], axis=1)


def _metadata(config: SimConfig, index: int) -> str:
    if config.metadata_path is not None:
        return load_metadata(config.metadata_path)
    return nominal_metadata(config.columns, config.rows, serial=f"99240000{index + 1:04d}")


def _material_table(prims: list[Prim]) -> dict[str, np.ndarray]:
    return {
        "albedo": np.array([p.material.albedo for p in prims] or [0.0]),
        "retro": np.array([p.material.retro for p in prims] or [0.0], float),
        "leafy": np.array([p.material.leafy for p in prims] or [False]),
        "cls": np.array([p.cls for p in prims] or [0], np.uint8),
        "inst": np.array([p.inst for p in prims] or [0], np.uint16),
    }
