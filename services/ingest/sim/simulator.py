"""YardSimulator: labelled synthetic OS0 scans of a procedural yard, for any truck pose and time.

    sim = YardSimulator(SimConfig(), seed=3, scenario=load_scenario("deploy/scenarios/default.yaml"))
    scan = sim.render("front", truck_pose=(x_m, y_m, yaw_rad), t_s=1.2)  # -> RawScan (staggered)

A frame is: rays of the sensor (XYZLut, staggered) moved by the mount pose and the truck pose; the
uneven ground (terrain.py), the static yard's BVH (built once) and the moving actors at t (built per
frame, cast only with the rays of their azimuth sectors); the truck's own body (deploy/config/
self_mask.yaml, cast once per sensor in the vehicle frame: labelled forklift, instance EGO_INSTANCE);
the return model (returns.py); then, in the image, mixed pixels at depth edges and dust / rain specks
(label 0, unlabeled). The per-pixel class and instance ids are those of the surface the ray hit (0 where
there is no return). Deterministic: the same (seed, sensor, t_s, pose) gives the same scan, whatever
the call order.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from forksense.contracts.classes import class_id
from forksense.lidar.mounts import DEFAULT_MOUNTS_FILE, Mount, load_mounts
from forksense.lidar.scan import RawScan
from forksense.lidar.self_mask import DEFAULT_SELF_MASK_FILE, EGO_INSTANCE, SelfMask, load_self_mask
from forksense.scenario import Scenario, YardSpec
from services.ingest.sim.effects import edge_effects, specks
from services.ingest.sim.materials import mid
from services.ingest.sim.prims import Prim, box
from services.ingest.sim.raycast import Hits, NumpyCaster, RayAzimuths, actor_sphere, cast_ground, make_caster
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
    noise: bool = True  # False: noise-free ranges, no dropouts, mixed pixels or specks (geometry checks)
    # The truck's own body (vehicle-frame boxes, the self mask; None: no body at all, e.g. to compare with
    # sensors on other vehicles). ego_returns False: rays that end on it give no return (as if the body
    # were masked in the sensor), True: labelled returns of it.
    self_mask_path: str | None = str(DEFAULT_SELF_MASK_FILE)
    ego_returns: bool = True
    stamp0_ns: int = Field(default=1_800_000_000_000_000_000, ge=0)


@dataclass
class _Sensor:
    index: int
    mount: MountSpec
    extrinsics: np.ndarray
    rays: SensorRays
    metadata_json: str
    origin_v: np.ndarray  # (3, N) float32 beam origins, vehicle frame (planar: fast)
    direction_v: np.ndarray  # (3, N) float32 unit directions, vehicle frame
    azimuths_v: RayAzimuths
    centre_v: np.ndarray  # mean beam origin in the vehicle frame (float64)
    ego: Hits  # each ray's hit on the truck's own body (vehicle frame; inf where it misses the body)
    start: Hits  # the flat ground (prim -2) and the body (prim -3) before the yard: fixed for a planar truck


class YardSimulator:
    """Renders labelled scans of one yard (scenario) for each configured sensor."""

    def __init__(self, config: SimConfig, seed: int, scenario: Scenario | None = None) -> None:
        self.config, self.seed = config, seed
        self.scenario = scenario or Scenario(name=f"procedural-{seed}", yard=YardSpec(seed=seed))
        self.yard: Yard = build_yard(self.scenario)
        # One metadata per sensor (distinct serial numbers); the same beam table, so the same rays.
        self.metadata = {m.sensor_id: _metadata(config, i) for i, m in enumerate(config.sensors)}
        rays = sensor_rays(next(iter(self.metadata.values())))
        self.self_mask: SelfMask | None = None
        self.ego_prims: list[Prim] = []
        if config.self_mask_path is not None:
            self.self_mask = load_self_mask(config.self_mask_path)
            self.ego_prims = ego_body(self.self_mask)
        self.sensors = {m.sensor_id: self._sensor(i, m, rays) for i, m in enumerate(config.sensors)}
        self.static_caster = make_caster(config.backend, self.yard.static)

    def _sensor(self, index: int, mount: MountSpec, rays: SensorRays) -> _Sensor:
        ext = mount.transform()
        o, d = rays.in_frame(ext)
        # The body is fixed in the vehicle frame: its hits are cast once, exactly.
        ego = NumpyCaster(self.ego_prims).cast(o, d)
        o32, d32 = o.astype(np.float32), d.astype(np.float32)
        # Sorted once in the vehicle frame: a truck yaw only shifts every azimuth by the same angle.
        az = RayAzimuths(o32, d32)
        meta = self.metadata[mount.sensor_id]
        planar = (np.ascontiguousarray(o32.T), np.ascontiguousarray(d32.T))
        return _Sensor(
            index, mount, ext, rays, meta, planar[0], planar[1], az, o.mean(0), ego, _start(o, d, ego)
        )

    def self_mask_image(self, sensor_id: str) -> np.ndarray:
        """(H, W) bool in the staggered layout: the pixels whose ray ends on the truck's own body."""
        s = self.sensors[sensor_id]
        return np.isfinite(s.ego.t_m).reshape(s.rays.h, s.rays.w)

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
        hits, prims, ground_mat = self._cast(sensor, origins, directions, azimuths, pose[2], t_s)
        idx = np.flatnonzero(np.isfinite(hits.t_m))  # the return model runs on rays that hit
        samples, cls, inst = self._surfaces(hits, idx, prims, ground_mat, directions[idx])
        rng = self._rng(sensor.index, t_s) if self.config.noise else None
        ret = detect(samples, rng)
        return self._scan(sensor, idx, ret, cls, inst, t_s, rng)

    def _rng(self, sensor_index: int, t_s: float) -> np.random.Generator:
        """Noise depends on (seed, sensor, time) only, so frames can be rendered in any order."""
        return np.random.default_rng([self.seed, sensor_index, int(round(t_s * 1e3)) % (1 << 32)])

    def _cast(self, sensor: _Sensor, origins, directions, az: RayAzimuths, yaw: float, t_s):
        """Nearest hit over the ground (prim -2), the truck's own body, the static yard and the actors.

        The ground and the body go first: their distance bounds every ray's search in the casters.
        Primitive indices: static yard, then the actors at t_s, then the body's parts.
        """
        start = sensor.start
        hits = Hits(start.t_m.copy(), start.prim.copy(), start.normal.copy())
        on_body = np.flatnonzero(start.prim == -3)
        hits.normal[on_body] = _turn(start.normal[on_body], yaw)
        hits.take_nearer(self.static_caster.cast(origins, directions, az, tmax=hits.t_m))
        prims = list(self.yard.static)
        groups, moving, dyn = self._actors_at(t_s)
        if groups:
            idx = self._actor_rays(az, groups, len(origins))
            if idx.size:
                found = dyn.cast(origins[idx], directions[idx], tmax=hits.t_m[idx])
                hits.take_nearer(found, idx, offset=len(prims))
            prims += moving
        ground = np.flatnonzero(hits.prim == -2)
        t, n, ground_mat = self.yard.ground.refine(origins[ground], directions[ground], hits.t_m[ground])
        hits.t_m[ground], hits.normal[ground] = t, n
        body = hits.prim == -3
        if self.config.ego_returns:
            hits.prim[body] = len(prims) + sensor.ego.prim[body]
        else:
            hits.t_m[body], hits.prim[body] = np.inf, -1
        return hits, prims + self.ego_prims, ground_mat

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

    def _surfaces(self, hits: Hits, idx: np.ndarray, prims: list[Prim], ground_mat, directions):
        """Distance, incidence and material of the rays idx (directions already taken); ground_mat:
        the ground material of the rays that end on the ground, in ray order."""
        n, prim, t_m = len(idx), hits.prim[idx], hits.t_m[idx]
        albedo, retro = np.zeros(n, np.float32), np.zeros(n, np.float32)
        leafy = np.zeros(n, bool)
        cls, inst = np.zeros(n, np.uint8), np.zeros(n, np.uint16)
        table = self._materials(prims)
        on_prim = prim >= 0
        k = prim[on_prim]
        albedo[on_prim], retro[on_prim] = table["albedo"][k], table["retro"][k]
        leafy[on_prim], cls[on_prim], inst[on_prim] = table["leafy"][k], table["cls"][k], table["inst"][k]
        on_ground = ~on_prim  # in ray order, as refine() gave their materials
        g, mat = self.yard.ground, ground_mat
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

    def _scan(self, sensor: _Sensor, idx: np.ndarray, ret, cls, inst, t_s: float, rng) -> RawScan:
        h, w = sensor.rays.h, sensor.rays.w
        stamp = self.config.stamp0_ns + int(round(t_s * 1e9))
        keep = idx[ret.valid]

        def image(values: np.ndarray, dtype) -> np.ndarray:
            out = np.zeros(h * w, dtype)
            out[keep] = values[ret.valid]
            return out.reshape(h, w)

        img = {
            "range_m": image(ret.range_m.astype(np.float32), np.float32),
            "reflectivity": image(ret.reflectivity, np.uint8),
            "signal": image(ret.signal, np.uint16),
            "labels": image(cls, np.uint8),
            "instances": image(inst, np.uint16),
        }
        if rng is not None:
            edge_effects(img, rng)
            specks(img, rng, rain=self.yard.rain)
        return RawScan(
            sensor=sensor.mount.sensor_id,
            frame_counter=int(round(t_s * 1e9)) // FRAME_PERIOD_NS,
            stamp_ns=stamp,
            reflectivity=img["reflectivity"],
            column_timestamp_ns=stamp + np.arange(w, dtype=np.uint64) * np.uint64(FRAME_PERIOD_NS // w),
            range_mm=np.rint(img["range_m"] * 1000.0).astype(np.uint32),
            signal=img["signal"],
            labels=img["labels"],
            instances=img["instances"],
        )


def _start(origins: np.ndarray, directions: np.ndarray, ego: Hits) -> Hits:
    """Each ray's nearest of the plane z = 0 and the truck's own body, in the vehicle frame: a planar
    truck pose moves neither (the ground's height field is applied later, to the rays that end there)."""
    t = cast_ground(origins, directions).astype(np.float32)
    prim = np.where(np.isfinite(t), -2, -1).astype(np.int32)
    normal = np.zeros((len(t), 3), np.float32)
    normal[:, 2] = 1.0
    body = ego.t_m < t
    t[body], prim[body], normal[body] = ego.t_m[body], -3, ego.normal[body]
    return Hits(t, prim, normal)


def ego_body(mask: SelfMask) -> list[Prim]:
    """The truck's own body parts as primitives (vehicle frame), labelled forklift / EGO_INSTANCE."""
    cls = class_id("forklift")
    out = []
    for part in mask.parts.values():
        x0, x1, y0, y1, z0, z1 = part.box
        mat = mid(part.material)
        out.append(box((x0 + x1) / 2, (y0 + y1) / 2, z0, x1 - x0, y1 - y0, z1 - z0, cls, EGO_INSTANCE, mat))
    return out


def _turn(v: np.ndarray, yaw: float) -> np.ndarray:
    """Vehicle-frame vectors (N, 3) turned by the truck's yaw (float32)."""
    c, s = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
    out = np.asarray(v, np.float32).copy()
    out[:, 0], out[:, 1] = c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]
    return out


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
