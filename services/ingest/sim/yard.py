"""The procedural outdoor yard: ground materials, perimeter, blocks of racks / parking / grass, actors.

Layout (yard frame, metres): the yard spans size_m around the origin; a main aisle of asphalt runs
along x at y in [-4.5, 4.5] with painted edge lines, a dashed centre line and a zebra crossing; 2-3
cross aisles run along y. Between the aisles lie blocks, each one of: rack rows with pallets, a car
park with painted stalls, a raised grass island behind a kerb (with trees and bushes), pallet storage
on gravel, or a warehouse. Buildings and walls close the perimeter. The same seed gives the same yard.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from forksense.contracts.classes import class_id
from forksense.scenario import ActorSpec, Place, RouteSpec, Scenario
from services.ingest.sim.actors import Actor, Path2D, make_actor, rack_parts
from services.ingest.sim.prims import Material, Prim, box, cyl

AISLE_HALF_M = 4.5
CROSS_HALF_M = 3.5
GROUND_RES_M = 0.05


@dataclass(frozen=True)
class GroundMaterial:
    name: str
    cls: int
    albedo: float
    retro: int = 0


GROUND_MATERIALS: tuple[GroundMaterial, ...] = (
    GroundMaterial("asphalt", class_id("driveable_ground"), 0.10),
    GroundMaterial("asphalt_patch", class_id("driveable_ground"), 0.16),
    GroundMaterial("gravel", class_id("other_ground"), 0.22),
    GroundMaterial("grass", class_id("other_ground"), 0.45),
    GroundMaterial("paint_white", class_id("lane_marking"), 0.55, 170),
    GroundMaterial("paint_yellow", class_id("lane_marking"), 0.45, 140),
    GroundMaterial("concrete", class_id("driveable_ground"), 0.28),
)
MAT = {m.name: i for i, m in enumerate(GROUND_MATERIALS)}


class GroundMap:
    """Material index per 5 cm cell of the plane z = 0; outside the raster the ground is gravel."""

    def __init__(self, size_m: tuple[float, float], margin_m: float = 60.0) -> None:
        self.x0 = -size_m[0] / 2 - margin_m
        self.y0 = -size_m[1] / 2 - margin_m
        nx = int(math.ceil((size_m[0] + 2 * margin_m) / GROUND_RES_M))
        ny = int(math.ceil((size_m[1] + 2 * margin_m) / GROUND_RES_M))
        self.grid = np.full((ny, nx), MAT["gravel"], np.uint8)
        self.cls = np.array([m.cls for m in GROUND_MATERIALS], np.uint8)
        self.albedo = np.array([m.albedo for m in GROUND_MATERIALS], np.float32)
        self.retro = np.array([m.retro for m in GROUND_MATERIALS], np.float32)

    def fill(self, material: str, x0: float, x1: float, y0: float, y1: float) -> None:
        """Paint an axis-aligned rectangle."""
        i0, i1 = (int(round((v - self.x0) / GROUND_RES_M)) for v in (min(x0, x1), max(x0, x1)))
        j0, j1 = (int(round((v - self.y0) / GROUND_RES_M)) for v in (min(y0, y1), max(y0, y1)))
        self.grid[max(j0, 0) : max(j1, 0), max(i0, 0) : max(i1, 0)] = MAT[material]

    def lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        i = np.floor((x - self.x0) / GROUND_RES_M).astype(np.int64)
        j = np.floor((y - self.y0) / GROUND_RES_M).astype(np.int64)
        inside = (i >= 0) & (j >= 0) & (i < self.grid.shape[1]) & (j < self.grid.shape[0])
        out = np.full(x.shape, MAT["gravel"], np.uint8)
        out[inside] = self.grid[j[inside], i[inside]]
        return out


@dataclass
class Yard:
    size_m: tuple[float, float]
    ground: GroundMap
    static: list[Prim]
    actors: list[Actor]  # moving things; static ones are folded into `static`
    route: RouteSpec
    cross_x_m: list[float]


class _Builder:
    def __init__(self, scenario: Scenario) -> None:
        self.spec = scenario.yard
        self.rng = np.random.default_rng(self.spec.seed)
        self.L, self.W = self.spec.size_m
        self.ground = GroundMap(self.spec.size_m)
        self._inst = itertools.count(1)
        self.static: list[Prim] = []
        self.actors: list[Actor] = []

    def inst(self) -> int:
        return next(self._inst)

    def uniform(self, a: float, b: float) -> float:
        return float(self.rng.uniform(a, b))


def build_yard(scenario: Scenario) -> Yard:
    """The yard of a scenario (its yard.seed fixes every random choice)."""
    b = _Builder(scenario)
    cross = _lay_ground(b)
    _perimeter(b)
    route = scenario.route or _procedural_route(b, cross)
    if scenario.yard.procedural:
        for rect in _blocks(b, cross):
            _fill_block(b, rect)
        _random_actors(b, cross, route)
    _keep_route_clear(b, route)
    procedural = list(b.actors)
    for spec in scenario.actors:
        _scripted_actor(b, spec, route)
    _clear_around_scripted(b, procedural)
    static = list(b.static)
    moving = []
    for actor in b.actors:
        (moving.append(actor) if actor.moving else static.extend(actor.prims_at(0.0)))
    return Yard(scenario.yard.size_m, b.ground, static, moving, route, cross)


# ---------------------------------------------------------------- ground and markings


def _lay_ground(b: _Builder) -> list[float]:
    g, L, W = b.ground, b.L, b.W
    g.fill("asphalt", -L / 2 + 1, L / 2 - 1, -W / 2 + 1, W / 2 - 1)
    for _ in range(int(b.rng.integers(2, 6))):  # repaired patches: same class, other albedo
        x, y = b.uniform(-L / 2, L / 2), b.uniform(-W / 2, W / 2)
        g.fill("asphalt_patch", x, x + b.uniform(2, 8), y, y + b.uniform(1, 4))
    n_cross = int(b.rng.integers(2, 4))
    span = L - 24
    cross = [-span / 2 + span * (k + 0.5) / n_cross + b.uniform(-3, 3) for k in range(n_cross)]
    if b.spec.cross_aisles_x_m is not None:
        cross = sorted(float(x) for x in b.spec.cross_aisles_x_m)
    _paint_main_aisle(b, cross)
    for x in cross:
        for side in (-1, 1):
            _dashed_or_solid(
                g, "paint_white", x + side * (CROSS_HALF_M - 0.2), True, AISLE_HALF_M, W / 2 - 3, 0
            )
    return cross


def _dashed_or_solid(g, mat, c, along_y, a0, a1, dash_m, width_m=0.12):
    """A painted line at c (x if along_y else y) from a0 to a1; dash_m > 0 makes it dashed."""
    step = 2 * dash_m if dash_m > 0 else (a1 - a0)
    for s in np.arange(a0, a1, step):
        e = min(s + (dash_m if dash_m > 0 else step), a1)
        if along_y:
            g.fill(mat, c - width_m / 2, c + width_m / 2, s, e)
        else:
            g.fill(mat, s, e, c - width_m / 2, c + width_m / 2)


def _paint_main_aisle(b: _Builder, cross: list[float]) -> None:
    g, L = b.ground, b.L
    gaps = sorted(cross)
    edges = [-L / 2 + 2] + [v for x in gaps for v in (x - CROSS_HALF_M, x + CROSS_HALF_M)] + [L / 2 - 2]
    for a0, a1 in zip(edges[::2], edges[1::2], strict=True):
        for side in (-1, 1):
            _dashed_or_solid(g, "paint_white", side * (AISLE_HALF_M - 0.25), False, a0, a1, 0)
    _dashed_or_solid(g, "paint_white", 0.0, False, -L / 2 + 2, L / 2 - 2, 3.0)
    x = b.uniform(-L / 3, L / 3)  # zebra crossing: stripes along the traffic direction
    for y in np.arange(-AISLE_HALF_M + 0.6, AISLE_HALF_M - 0.5, 1.0):
        g.fill("paint_white", x - 1.5, x + 1.5, y, y + 0.5)
    for xc in cross:  # yellow stop lines before each crossing
        g.fill("paint_yellow", xc - CROSS_HALF_M - 0.8, xc - CROSS_HALF_M - 0.5, -AISLE_HALF_M + 0.4, -0.2)


# ---------------------------------------------------------------- perimeter


def _perimeter(b: _Builder) -> None:
    L, W, bld = b.L, b.W, class_id("building")
    x = -L / 2
    while x < L / 2 - 4:  # warehouses along the north edge, with gaps
        length = min(b.uniform(15, 35), L / 2 - x)
        if b.rng.random() < 0.8:
            height = b.uniform(6, 14)
            mat = Material(b.uniform(0.2, 0.6))
            b.static += _long_box(x, x + length, W / 2, W / 2 + 12, height, bld, mat)
        x += length + b.uniform(0, 5)
    wall = Material(b.uniform(0.2, 0.5))
    b.static += _long_box(-L / 2, L / 2, -W / 2 - 0.3, -W / 2, b.uniform(2.0, 3.0), bld, wall)
    for xs in (-L / 2, L / 2):
        b.static += _long_box(xs - 0.15, xs + 0.15, -W / 2, W / 2, b.uniform(2.0, 3.0), bld, wall)
    veg = class_id("vegetation")
    for x in np.arange(-L / 2, L / 2, b.uniform(6, 10)):  # a tree line outside the south wall
        _tree(b, x + b.uniform(-2, 2), -W / 2 - b.uniform(3, 8), veg)


def _long_box(x0, x1, y0, y1, height, cls, mat, piece_m: float = 8.0) -> list[Prim]:
    """An axis-aligned box standing on the ground, cut into pieces of at most piece_m along its long
    side: the same surface, but small bounding spheres keep the numpy caster's culling effective."""
    along_x = (x1 - x0) >= (y1 - y0)
    a0, a1 = (x0, x1) if along_x else (y0, y1)
    n = max(1, int(math.ceil((a1 - a0) / piece_m)))
    cuts = np.linspace(a0, a1, n + 1)
    out = []
    for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
        if along_x:
            out.append(box((lo + hi) / 2, (y0 + y1) / 2, 0, hi - lo, y1 - y0, height, cls, 0, mat))
        else:
            out.append(box((x0 + x1) / 2, (lo + hi) / 2, 0, x1 - x0, hi - lo, height, cls, 0, mat))
    return out


def _tree(b: _Builder, x: float, y: float, veg: int, into: list[Prim] | None = None) -> None:
    into = b.static if into is None else into
    trunk_h = b.uniform(1.5, 3.0)
    leaves = Material(b.uniform(0.35, 0.55), leafy=True)
    into.append(cyl(x, y, 0, b.uniform(0.1, 0.25), trunk_h + 0.5, veg, 0, Material(0.2)))
    r = b.uniform(1.2, 2.8)
    into.append(cyl(x, y, trunk_h, r, b.uniform(1.5, 3.0), veg, 0, leaves))
    into.append(cyl(x, y, trunk_h + 2.0, r * 0.6, b.uniform(1.0, 2.0), veg, 0, leaves))


# ---------------------------------------------------------------- blocks


def _blocks(b: _Builder, cross: list[float]) -> list[tuple[float, float, float, float]]:
    xs = (
        [-b.L / 2 + 2]
        + [v for x in sorted(cross) for v in (x - CROSS_HALF_M, x + CROSS_HALF_M)]
        + [b.L / 2 - 2]
    )
    out = []
    for x0, x1 in zip(xs[::2], xs[1::2], strict=True):
        out.append((x0 + 0.5, x1 - 0.5, AISLE_HALF_M + 0.5, b.W / 2 - 1.5))
        out.append((x0 + 0.5, x1 - 0.5, -b.W / 2 + 1.5, -AISLE_HALF_M - 0.5))
    return out


def _fill_block(b: _Builder, rect) -> None:
    kind = b.rng.choice(["racks", "racks", "parking", "grass", "storage", "warehouse"])
    {"racks": _rack_block, "parking": _parking_block, "grass": _grass_block,
     "storage": _storage_block, "warehouse": _warehouse_block}[kind](b, rect)  # fmt: skip


def _rack_block(b: _Builder, rect) -> None:
    x0, x1, y0, y1 = rect
    limit = b.spec.racks
    bays = max(1, int((x1 - x0 - 2) // 2.7))
    for y in np.arange(y0 + 1.0, y1 - 1.0, 4.6):  # rows with 3.5 m aisles between them
        if limit is not None and sum(a.kind == "rack" for a in b.actors) >= limit:
            return
        path = Path2D([((x0 + x1) / 2, float(y))], yaw_rad=0.0)
        inst = b.inst()
        b.actors.append(Actor("rack", inst, rack_parts(inst, b.rng, b.inst, min(bays, 8)), path))
    if b.rng.random() < 0.7 and _count(b, "forklift", parked=True) < (b.spec.parked_forklifts or 3):
        _parked(b, "forklift", b.uniform(x0 + 2, x1 - 2), y0 + 1.0 + 2.3 if y0 > 0 else y1 - 3.3, 0.0)


def _count(b: _Builder, kind: str, parked: bool) -> int:
    return sum(a.kind == kind and a.moving != parked for a in b.actors)


def _parked(b: _Builder, kind: str, x: float, y: float, yaw: float) -> None:
    b.actors.append(make_actor(kind, b.inst(), Path2D([(x, y)], yaw_rad=yaw), b.rng, b.inst))


def _parking_block(b: _Builder, rect) -> None:
    x0, x1, y0, y1 = rect
    limit = b.spec.cars
    b.ground.fill("asphalt", x0, x1, y0, y1)
    y = y0 + 0.5 if y0 > 0 else y1 - 5.5  # one row of stalls, 2.6 x 5 m, at the far side
    for x in np.arange(x0 + 0.5, x1 - 2.6, 2.6):
        b.ground.fill("paint_white", x, x + 0.12, y, y + 5.0)
        cars = sum(a.kind == "car" for a in b.actors)
        if b.rng.random() < 0.6 and (limit is None or cars < limit):
            _parked(b, "car", x + 1.3, y + 2.5, math.pi / 2 + (math.pi if b.rng.random() < 0.5 else 0))


def _grass_block(b: _Builder, rect) -> None:
    x0, x1, y0, y1 = rect
    other, veg = class_id("other_ground"), class_id("vegetation")
    kerb_h = b.uniform(0.1, 0.16)
    # raised island: its top is grass, its sides are the kerb (both other_ground)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    parts = [box(cx, cy, 0, x1 - x0 - 1, y1 - y0 - 1, kerb_h, other, 0, Material(0.42))]
    for _ in range(int(b.rng.integers(1, 5))):
        _tree(b, b.uniform(x0 + 2, x1 - 2), b.uniform(y0 + 2, y1 - 2), veg, parts)
    for _ in range(int(b.rng.integers(2, 8))):
        x, y, r = b.uniform(x0 + 1.5, x1 - 1.5), b.uniform(y0 + 1.5, y1 - 1.5), b.uniform(0.4, 1.2)
        leaves = Material(b.uniform(0.35, 0.55), leafy=True)
        parts.append(cyl(x, y, kerb_h, r, b.uniform(0.5, 1.3), veg, 0, leaves))
    _fixed_group(b, "grass_island", parts)


def _fixed_group(b: _Builder, kind: str, parts_in_yard: list[Prim]) -> None:
    """Procedural scenery as a standing actor (identity pose), so it can be cleared off routes."""
    b.actors.append(Actor(kind, 0, parts_in_yard, Path2D([(0.0, 0.0)], yaw_rad=0.0)))


def _storage_block(b: _Builder, rect) -> None:
    x0, x1, y0, y1 = rect
    b.ground.fill("gravel", x0, x1, y0, y1)
    for _ in range(int(b.rng.integers(4, 14))):
        x, y = b.uniform(x0 + 1, x1 - 1), b.uniform(y0 + 1, y1 - 1)
        _parked(b, "pallet", x, y, b.uniform(0, math.pi))
    if b.rng.random() < 0.5:  # a shipping container
        inst, mat = b.inst(), Material(b.uniform(0.2, 0.6))
        prim = box(0, 0, 0, 6.06, 2.44, 2.59, class_id("object"), inst, mat)
        path = Path2D([((x0 + x1) / 2, (y0 + y1) / 2)], yaw_rad=b.uniform(0, 0.3))
        b.actors.append(Actor("container", inst, [prim], path))


def _warehouse_block(b: _Builder, rect) -> None:
    x0, x1, y0, y1 = rect
    b.ground.fill("concrete", x0, x1, y0, y1)
    cx, cy, height = (x0 + x1) / 2, (y0 + y1) / 2, b.uniform(5, 12)
    mat = Material(b.uniform(0.2, 0.6))
    _fixed_group(
        b, "warehouse", [box(cx, cy, 0, x1 - x0 - 2, y1 - y0 - 2, height, class_id("building"), 0, mat)]
    )


# ---------------------------------------------------------------- route and actors


def _procedural_route(b: _Builder, cross: list[float]) -> RouteSpec:
    """Along the right-hand lane of the main aisle, sometimes turning into a cross aisle."""
    start = (-b.L / 2 + 6, -2.0)
    if b.rng.random() < 0.5:
        pts = [start, (b.L / 2 - 6, -2.0)]
    else:
        xc = float(b.rng.choice(cross)) + 1.75
        pts = [start, (xc, -2.0), (xc, (1 if b.rng.random() < 0.5 else -1) * (b.W / 2 - 5))]
    return RouteSpec(waypoints_m=pts, planned_speed_mps=b.uniform(1.0, 2.0))


def _near_route_things(b: _Builder, route: RouteSpec) -> None:
    """Parked cars, forklifts and pallets beside the first 60 m of the route, where the truck's
    sensors see them up close (the yard's blocks alone leave these classes rare in the data)."""
    wanted = {"car": (b.spec.cars, 1, 5), "forklift": (b.spec.parked_forklifts, 1, 4), "pallet": (None, 2, 8)}
    for kind, (limit, lo, hi) in wanted.items():
        have = sum(a.kind == kind and not a.moving for a in b.actors)
        n = int(b.rng.integers(lo, hi)) if limit is None else max(0, limit - have)
        for _ in range(n):
            s = b.uniform(3.0, min(60.0, route.length_m()))
            lateral = -b.uniform(3.8, 8.0) if b.rng.random() < 0.6 else b.uniform(7.0, 10.0)
            x, y = route.place(Place(route_s_m=s, lateral_m=lateral))
            yaw = route.pose_at(s)[2] + (math.pi / 2) * int(b.rng.integers(0, 4)) + b.uniform(-0.2, 0.2)
            actor = make_actor(kind, b.inst(), Path2D([(x, y)], yaw_rad=yaw), b.rng, b.inst)
            if _is_free(b, actor):
                b.actors.append(actor)


def _is_free(b: _Builder, actor: Actor, margin_m: float = 0.3) -> bool:
    """No overlap (bounding circles of the parts) with standing things already placed."""
    mine = [p.bounding_sphere() for p in actor.prims_at(0.0)]
    for other in b.actors:
        if other.moving:
            continue
        for p in other.prims_at(0.0):
            c, r = p.bounding_sphere()
            for c2, r2 in mine:
                if math.dist(c[:2], c2[:2]) < r + r2 + margin_m and min(r, r2) < 3.0 or _inside(c2, p):
                    return False
    return True


def _inside(c: np.ndarray, p: Prim) -> bool:
    """Whether a point's footprint falls inside a large primitive's footprint (warehouses, islands)."""
    return _footprint_distance(np.asarray([c[:2]]), p) <= 0.0


def _random_actors(b: _Builder, cross: list[float], route: RouteSpec) -> None:
    _near_route_things(b, route)
    n_persons = b.spec.persons if b.spec.persons is not None else int(b.rng.integers(5, 15))
    for _ in range(n_persons):
        b.actors.append(_random_person(b, cross, route))
    n_fl = b.spec.moving_forklifts if b.spec.moving_forklifts is not None else int(b.rng.integers(1, 4))
    for _ in range(n_fl):
        if b.rng.random() < 0.5:  # along the main aisle, on the far lane
            pts = [(-b.L / 2 + 4, 2.2), (b.L / 2 - 4, 2.2)]
        else:
            x = float(b.rng.choice(cross)) - 1.75
            pts = [(x, b.W / 2 - 4), (x, -b.W / 2 + 4)]
        if b.rng.random() < 0.5:
            pts = pts[::-1]
        path = Path2D(pts, b.uniform(1.0, 2.5), b.uniform(-20, 0), loop=True)
        b.actors.append(make_actor("forklift", b.inst(), path, b.rng, b.inst))
    n_tp = b.spec.test_pieces if b.spec.test_pieces is not None else int(b.rng.integers(0, 3))
    kinds = ["test_piece_standing", "test_piece_lying", "test_piece_leg"]
    for _ in range(n_tp):
        s = b.uniform(5, route.length_m())
        x, y, yaw = route.pose_at(s)
        off = b.uniform(2.0, 3.5) * (1 if b.rng.random() < 0.5 else -1)
        path = Path2D([(x - math.sin(yaw) * off, y + math.cos(yaw) * off)], yaw_rad=b.uniform(0, math.pi))
        b.actors.append(make_actor(str(b.rng.choice(kinds)), b.inst(), path, b.rng, b.inst))


def _random_person(b: _Builder, cross: list[float], route: RouteSpec) -> Actor:
    modes = ["near_route"] * 3 + ["cross_main", "along_main", "cross_aisle", "standing"]
    mode = b.rng.choice(modes)
    x = b.uniform(-b.L / 2 + 5, b.L / 2 - 5)
    if mode == "near_route":  # where the truck will be soon: most frames see these up close
        s = b.uniform(4.0, min(60.0, route.length_m()))
        a, c = b.uniform(1.5, 7.0) * (1 if b.rng.random() < 0.5 else -1), b.uniform(-7.0, 7.0)
        pts = [
            route.place(Place(route_s_m=s, lateral_m=a)),
            route.place(Place(route_s_m=s + b.uniform(-4, 4), lateral_m=c)),
        ]
    elif mode == "cross_main":
        pts = [(x, -AISLE_HALF_M - 0.5), (x + b.uniform(-3, 3), AISLE_HALF_M + 0.5)]
    elif mode == "along_main":
        y = b.uniform(-AISLE_HALF_M, AISLE_HALF_M) * 0.9
        pts = [(x, y), (x + b.uniform(-15, 15), y)]
    elif mode == "cross_aisle":
        xc = float(b.rng.choice(cross)) + b.uniform(-3, 3)
        pts = [(xc, b.uniform(-b.W / 2 + 4, b.W / 2 - 4)), (xc, b.uniform(-b.W / 2 + 4, b.W / 2 - 4))]
    else:
        pts = [(x, b.uniform(-AISLE_HALF_M - 1, AISLE_HALF_M + 1))]
    if b.rng.random() < 0.5:
        pts = pts[::-1]
    speed = b.uniform(0.8, 1.8) if len(pts) > 1 else 0.0
    path = Path2D(pts, speed, b.uniform(-10, 5), loop=True, yaw_rad=None if speed else b.uniform(0, 6.28))
    return make_actor("person", b.inst(), path, b.rng, b.inst, vest=b.rng.random() < 0.5)


def _keep_route_clear(b: _Builder, route: RouteSpec) -> None:
    """Drop procedural standing things (not test pieces) within clear_route_m of the route."""
    pts = np.array(route.points())

    def keep(a: Actor) -> bool:
        if a.moving or a.kind.startswith("test_piece"):
            return True
        return _route_distance(pts, a.prims_at(0.0)) >= b.spec.clear_route_m

    b.actors = [a for a in b.actors if keep(a)]


def _clear_around_scripted(b: _Builder, procedural: list[Actor], margin_m: float = 0.8) -> None:
    """Drop procedural standing things that a scripted actor stands in or walks through."""
    scripted = [a for a in b.actors if all(a is not p for p in procedural)]
    paths = [np.array(a.path.points + a.path.points[-1:]) for a in scripted]
    reach = [_actor_radius(a) for a in scripted]

    def blocked(a: Actor) -> bool:
        if a.moving:
            return False
        parts = a.prims_at(0.0)
        return any(_route_distance(pts, parts) < r + margin_m for pts, r in zip(paths, reach, strict=True))

    b.actors = [a for a in b.actors if all(a is not p for p in procedural) or not blocked(a)]


def _actor_radius(a: Actor) -> float:
    return max(float(np.linalg.norm(p.pose[:2, 3])) + p.bounding_sphere()[1] for p in a.parts)


def _route_distance(pts: np.ndarray, parts: list[Prim]) -> float:
    """Smallest ground-plane distance from a polyline to the footprints of some primitives."""
    samples = [pts[:1]]
    for a, c in zip(pts[:-1], pts[1:], strict=True):
        n = max(2, int(np.ceil(np.linalg.norm(c - a) / 0.25)) + 1)
        samples.append(a + np.linspace(0, 1, n)[:, None] * (c - a))
    xy = np.concatenate(samples)
    return min(_footprint_distance(xy, p) for p in parts)


def _footprint_distance(xy: np.ndarray, p: Prim) -> float:
    local = (xy - p.pose[:2, 3]) @ p.pose[:2, :2]  # yaw-only frames; tilted parts are small
    if p.kind == "box":
        gap = np.maximum(np.abs(local) - np.array(p.half[:2]), 0.0)
        return float(np.min(np.linalg.norm(gap, axis=1)))
    return float(np.min(np.linalg.norm(local, axis=1))) - p.half[0]


def _scripted_actor(b: _Builder, spec: ActorSpec, route: RouteSpec) -> None:
    pts = [route.place(p) for p in spec.path]
    yaw = None if spec.yaw_deg is None else math.radians(spec.yaw_deg)
    if yaw is None and len(pts) == 1:
        yaw = route.pose_at(spec.path[0].route_s_m or 0.0)[2]
    path = Path2D(pts, spec.speed_mps, spec.start_t_s, spec.loop, yaw)
    b.actors.append(make_actor(spec.kind, b.inst(), path, b.rng, b.inst, vest=spec.vest))
