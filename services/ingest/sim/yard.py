"""The procedural outdoor yard: ground and terrain, perimeter, blocks of racks / parking / grass, actors.

Layout (yard frame, metres): the yard spans size_m around the origin; a main aisle of asphalt runs
along x at y in [-4.5, 4.5] with painted edge lines, a dashed centre line and a zebra crossing; 2-3
cross aisles run along y, with lamp posts and bollards. The ground undulates by a few cm and has
potholes, puddles and patches (terrain.py). Between the aisles lie blocks, each one of: rack rows with
pallets, a car park with painted stalls, a raised grass island behind a kerb (trees, bushes, hedges),
storage on gravel (pallets, pallet stacks, drums, a container), or a warehouse (sometimes with a loading
dock and its ramp). Warehouses, walls and fences close the perimeter; beyond the south wall a tree line
stands on a grassed embankment. One yard in five is rainy (wet ground, rain specks). The same seed gives
the same yard.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from forksense.contracts.classes import class_id
from forksense.scenario import ActorSpec, Path2D, Place, RouteSpec, Scenario, track
from services.ingest.sim import scenery
from services.ingest.sim.actors import Actor, make_actor, rack_parts
from services.ingest.sim.materials import calibration, material
from services.ingest.sim.prims import Material, Prim, box
from services.ingest.sim.terrain import GROUND_MATERIALS, MAT, GroundMap, pothole, undulation

__all__ = ["GROUND_MATERIALS", "MAT", "GroundMap", "Yard", "build_yard"]

AISLE_HALF_M = 4.5
CROSS_HALF_M = 3.5


@dataclass
class Yard:
    size_m: tuple[float, float]
    ground: GroundMap
    static: list[Prim]
    actors: list[Actor]  # moving things; static ones are folded into `static`
    route: RouteSpec
    cross_x_m: list[float]
    rain: bool = False  # wet ground and rain specks


class _Builder:
    def __init__(self, scenario: Scenario) -> None:
        self.spec = scenario.yard
        self.rng = np.random.default_rng(self.spec.seed)
        self.L, self.W = self.spec.size_m
        self.ground = GroundMap(self.spec.size_m, self.rng)
        specks = calibration()["specks"]
        self.rain = bool(self.rng.random() < specks["rain_share_of_yards"])
        if self.rain:
            self.ground.wet(float(specks["wet_ground"]))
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
    _terrain(b)
    _perimeter(b)
    route = scenario.route or _procedural_route(b, cross)
    if scenario.yard.procedural:
        for rect in _blocks(b, cross):
            _fill_block(b, rect)
        _street_furniture(b, cross)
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
    return Yard(scenario.yard.size_m, b.ground, static, moving, route, cross, b.rain)


# ---------------------------------------------------------------- ground and markings


def _lay_ground(b: _Builder) -> list[float]:
    g, L, W = b.ground, b.L, b.W
    g.fill("asphalt", -L / 2 + 1, L / 2 - 1, -W / 2 + 1, W / 2 - 1)
    for _ in range(int(b.rng.integers(2, 6))):  # repaired patches: same class, other albedo
        x, y = b.uniform(-L / 2, L / 2), b.uniform(-W / 2, W / 2)
        g.fill("asphalt_patch", x, x + b.uniform(2, 8), y, y + b.uniform(1, 4))
    for _ in range(int(b.rng.integers(0, 4))):  # worn lines repainted with retroreflective beads
        x = b.uniform(-L / 3, L / 3)
        g.fill("paint_beaded", x, x + b.uniform(3, 10), -AISLE_HALF_M + 0.19, -AISLE_HALF_M + 0.31)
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


def _terrain(b: _Builder) -> None:
    """Gentle undulation everywhere, potholes and puddles on the asphalt (none on the main aisle's
    right-hand lane, y in [-4, 0], where routes run and the truck is taken to stand level)."""
    g = b.ground
    g.add_heights(undulation(b.rng, b.uniform(0.01, 0.04)))
    for _ in range(int(b.rng.integers(2, 10))):
        x, y = (
            b.uniform(-b.L / 2 + 3, b.L / 2 - 3),
            b.uniform(0.5, b.W / 2 - 3) * (1 if b.rng.random() < 0.6 else -1),
        )
        if -4.5 < y < 0.5:
            continue
        r = b.uniform(0.25, 0.7)
        g.add_heights(pothole(x, y, r, b.uniform(0.03, 0.09)), (x - r, x + r, y - r, y + r))
        if b.rain or b.rng.random() < 0.3:  # water in the pothole: a dark, specular patch
            g.fill("puddle", x - 0.6 * r, x + 0.6 * r, y - 0.6 * r, y + 0.6 * r)


# ---------------------------------------------------------------- perimeter


def _perimeter(b: _Builder) -> None:
    L, W, bld = b.L, b.W, class_id("building")
    x = -L / 2
    while x < L / 2 - 4:  # warehouses along the north edge, with gaps
        length = min(b.uniform(15, 35), L / 2 - x)
        if b.rng.random() < 0.8:
            height = b.uniform(6, 14)
            b.static += _long_box(x, x + length, W / 2, W / 2 + 12, height, bld, material("building", b.rng))
        x += length + b.uniform(0, 5)
    wall = material("wall", b.rng)
    _south_edge(b, wall)
    for xs in (-L / 2, L / 2):
        b.static += _long_box(xs - 0.15, xs + 0.15, -W / 2, W / 2, b.uniform(2.0, 3.0), bld, wall)
    # beyond the south edge: a grassed embankment with a tree line and bushes on it
    rise, run = b.uniform(0.5, 3.0), b.uniform(6.0, 14.0)
    b.static.append(
        scenery.embankment(-L / 2 - 20, L / 2 + 20, -W / 2 - 1.0, -1, rise, run, material("grass", b.rng))
    )
    for x in np.arange(-L / 2, L / 2, b.uniform(5, 9)):
        d = b.uniform(2.5, run)
        z0 = rise * (d - 1.0) / run
        b.static += scenery.tree(b.rng, x + b.uniform(-2, 2), -W / 2 - d, z0)
        if b.rng.random() < 0.5:
            b.static += scenery.bush(b.rng, x + b.uniform(-3, 3), -W / 2 - d + 1.5, max(z0 - 0.2, 0.0))


def _south_edge(b: _Builder, wall: Material) -> None:
    """The south boundary: wall sections and wire-mesh fence sections (the trees show through)."""
    L, W, bld = b.L, b.W, class_id("building")
    cuts = np.linspace(-L / 2, L / 2, int(b.rng.integers(2, 6)) + 1)
    for x0, x1 in zip(cuts[:-1], cuts[1:], strict=True):
        if b.rng.random() < 0.5:
            b.static += scenery.fence(b.rng, (float(x0), -W / 2 - 0.15), (float(x1), -W / 2 - 0.15))
        else:
            b.static += _long_box(x0, x1, -W / 2 - 0.3, -W / 2, b.uniform(2.0, 3.0), bld, wall)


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
    other = class_id("other_ground")
    kerb_h = b.uniform(0.1, 0.16)
    # raised island: its top is grass, its sides are the kerb (both other_ground)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    parts = [box(cx, cy, 0, x1 - x0 - 1, y1 - y0 - 1, kerb_h, other, 0, material("kerb", b.rng))]
    for _ in range(int(b.rng.integers(1, 5))):
        parts += scenery.tree(b.rng, b.uniform(x0 + 2, x1 - 2), b.uniform(y0 + 2, y1 - 2), kerb_h)
    for _ in range(int(b.rng.integers(2, 9))):
        parts += scenery.bush(b.rng, b.uniform(x0 + 1.5, x1 - 1.5), b.uniform(y0 + 1.5, y1 - 1.5), kerb_h)
    if b.rng.random() < 0.5:  # a hedge along the island's far edge
        yh = y1 - 1.2 if y0 > 0 else y0 + 1.2
        parts += scenery.hedge(b.rng, (x0 + 1.0, yh), (x1 - 1.0, yh), kerb_h)
    _fixed_group(b, "grass_island", parts)


def _fixed_group(b: _Builder, kind: str, parts_in_yard: list[Prim], inst: int = 0) -> None:
    """Procedural scenery as a standing actor (identity pose), so it can be cleared off routes."""
    b.actors.append(Actor(kind, inst, parts_in_yard, Path2D([(0.0, 0.0)], yaw_rad=0.0)))


def _storage_block(b: _Builder, rect) -> None:
    x0, x1, y0, y1 = rect
    b.ground.fill("gravel", x0, x1, y0, y1)
    for _ in range(int(b.rng.integers(4, 14))):
        x, y = b.uniform(x0 + 1, x1 - 1), b.uniform(y0 + 1, y1 - 1)
        _parked(b, "pallet", x, y, b.uniform(0, math.pi))
    for _ in range(int(b.rng.integers(0, 4))):
        inst = b.inst()
        x, y = b.uniform(x0 + 1, x1 - 1), b.uniform(y0 + 1, y1 - 1)
        _fixed_group(b, "pallet_stack", scenery.pallet_stack(b.rng, x, y, b.uniform(0, math.pi), inst), inst)
    if b.rng.random() < 0.6:
        x, y = b.uniform(x0 + 1, x1 - 3), b.uniform(y0 + 1, y1 - 3)
        _fixed_group(b, "barrels", scenery.barrels(b.rng, x, y, b.inst))
    if b.rng.random() < 0.5:  # a shipping container
        inst = b.inst()
        prim = box(0, 0, 0, 6.06, 2.44, 2.59, class_id("object"), inst, material("painted_steel", b.rng))
        path = Path2D([((x0 + x1) / 2, (y0 + y1) / 2)], yaw_rad=b.uniform(0, 0.3))
        b.actors.append(Actor("container", inst, [prim], path))


def _warehouse_block(b: _Builder, rect) -> None:
    """A warehouse; on a wide block, a loading dock with its ramp in front of the aisle-side face."""
    x0, x1, y0, y1 = rect
    b.ground.fill("concrete", x0, x1, y0, y1)
    side = 1 if y0 > 0 else -1  # +1: the block lies north of the main aisle
    dock = x1 - x0 > 24 and b.rng.random() < 0.6
    face = (y0 + 5.0 if side > 0 else y1 - 5.0) if dock else (y0 + 1.0 if side > 0 else y1 - 1.0)
    far = y1 - 1.0 if side > 0 else y0 + 1.0
    cx, height = (x0 + x1) / 2, b.uniform(5, 12)
    mat = material("building", b.rng)
    parts = [box(cx, (face + far) / 2, 0, x1 - x0 - 2, abs(far - face), height, class_id("building"), 0, mat)]
    if dock:
        parts += scenery.loading_dock(b.rng, x0 + 14.0, x1 - 1.0, face, side)
    _fixed_group(b, "warehouse", parts)


def _street_furniture(b: _Builder, cross: list[float]) -> None:
    """Lamp posts along the main aisle and bollards at the corners of the cross aisles."""
    for side in (-1, 1):
        x = -b.L / 2 + b.uniform(4, 12)
        while x < b.L / 2 - 4:
            if all(abs(x - xc) > CROSS_HALF_M + 1.0 for xc in cross):
                facing = -side * math.pi / 2
                _fixed_group(b, "pole", scenery.light_pole(b.rng, x, side * (AISLE_HALF_M + 0.6), facing))
            x += b.uniform(18, 30)
    for xc in cross:
        for sx in (-1, 1):
            for sy in (-1, 1):
                if b.rng.random() < 0.5:
                    inst = b.inst()
                    pos = (xc + sx * (CROSS_HALF_M + 0.4), sy * (AISLE_HALF_M + 0.4))
                    _fixed_group(b, "bollard", scenery.bollard(b.rng, *pos, inst), inst)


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
    mine = _circles(actor)
    for other in b.actors:
        if other.moving:
            continue
        theirs = _circles(other)
        d = np.linalg.norm(mine[:, None, :2] - theirs[None, :, :2], axis=2)
        r1, r2 = mine[:, None, 2], theirs[None, :, 2]
        if np.any((d < r1 + r2 + margin_m) & (np.minimum(r1, r2) < 3.0)):
            return False
        big = [p for p, r in zip(other.prims_at(0.0), theirs[:, 2], strict=True) if r >= 3.0]
        if any(_footprint_distance(mine[:, :2], p) <= 0.0 for p in big):  # inside a warehouse, an island
            return False
    return True


def _circles(a: Actor) -> np.ndarray:
    """(N, 3) ground-plane bounding circles [x, y, r] of a standing actor's parts, cached on it."""
    cached = getattr(a, "_circles", None)
    if cached is None:
        spheres = [p.bounding_sphere() for p in a.prims_at(0.0)]
        cached = np.array([[c[0], c[1], r] for c, r in spheres]).reshape(-1, 3)
        a._circles = cached  # type: ignore[attr-defined]
    return cached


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
    modes = ["near_route"] * 3 + ["cross_main", "along_main", "cross_aisle", "standing", "occluded"]
    mode = b.rng.choice(modes)
    x = b.uniform(-b.L / 2 + 5, b.L / 2 - 5)
    cover = [a for a in b.actors if not a.moving and a.kind in ("car", "pallet", "forklift", "container")]
    if mode == "occluded" and cover:  # just behind a parked thing, seen from the aisle
        pts = [_behind(b, cover[int(b.rng.integers(len(cover)))])]
    elif mode == "near_route":  # where the truck will be soon: most frames see these up close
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
    if speed:
        kind = "carry" if b.rng.random() < 0.2 else "walk"
    else:
        kind = str(b.rng.choice(["stand", "stand", "crouch", "bend", "kneel", "carry"]))
    return make_actor("person", b.inst(), path, b.rng, b.inst, vest=b.rng.random() < 0.5, pose_kind=kind)


def _behind(b: _Builder, a: Actor) -> tuple[float, float]:
    """A spot just beyond a standing thing, on its side away from the main aisle."""
    cx, cy = a.path.points[0]
    away = 1.0 if cy >= 0 else -1.0
    return (cx + b.uniform(-0.8, 0.8), cy + away * (_actor_radius(a) * 0.6 + b.uniform(0.5, 1.0)))


def _keep_route_clear(b: _Builder, route: RouteSpec) -> None:
    """Drop procedural standing things (not test pieces) within clear_route_m of the route."""
    pts = np.array(route.points())

    def keep(a: Actor) -> bool:
        if a.moving or a.kind.startswith("test_piece"):
            return True
        return _route_distance(pts, a.prims_at(0.0), _circles(a)) >= b.spec.clear_route_m

    b.actors = [a for a in b.actors if keep(a)]


def _clear_around_scripted(b: _Builder, procedural: list[Actor], margin_m: float = 0.8) -> None:
    """Drop procedural standing things that a scripted actor stands in or walks through."""
    scripted = [a for a in b.actors if all(a is not p for p in procedural)]
    paths = [np.array(a.path.points + a.path.points[-1:]) for a in scripted]
    reach = [_actor_radius(a) for a in scripted]

    def blocked(a: Actor) -> bool:
        if a.moving:
            return False
        parts, circles = a.prims_at(0.0), _circles(a)
        return any(
            _route_distance(pts, parts, circles) < r + margin_m for pts, r in zip(paths, reach, strict=True)
        )

    b.actors = [a for a in b.actors if all(a is not p for p in procedural) or not blocked(a)]


def _actor_radius(a: Actor) -> float:
    return max(float(np.linalg.norm(p.pose[:2, 3])) + p.bounding_sphere()[1] for p in a.local_prims())


def _route_distance(pts: np.ndarray, parts: list[Prim], circles: np.ndarray | None = None) -> float:
    """Smallest ground-plane distance from a polyline to the footprints of some primitives."""
    samples = [pts[:1]]
    for a, c in zip(pts[:-1], pts[1:], strict=True):
        n = max(2, int(np.ceil(np.linalg.norm(c - a) / 0.25)) + 1)
        samples.append(a + np.linspace(0, 1, n)[:, None] * (c - a))
    xy = np.concatenate(samples)
    # A bounding circle is never farther than its part's footprint: exact distances only for the parts
    # whose circle is nearer than the best exact distance found so far.
    if circles is None:
        circles = np.array([[*p.bounding_sphere()[0][:2], p.bounding_sphere()[1]] for p in parts])
    lower = np.min(np.linalg.norm(xy[None, :, :] - circles[:, None, :2], axis=2), axis=1) - circles[:, 2]
    best = math.inf
    for i in np.argsort(lower):
        if lower[i] >= best:
            break
        best = min(best, _footprint_distance(xy, parts[i]))
    return best


def _footprint_distance(xy: np.ndarray, p: Prim) -> float:
    local = (xy - p.pose[:2, 3]) @ p.pose[:2, :2]  # yaw-only frames; tilted parts are small
    if p.kind == "box":
        gap = np.maximum(np.abs(local) - np.array(p.half[:2]), 0.0)
        return float(np.min(np.linalg.norm(gap, axis=1)))
    return float(np.min(np.linalg.norm(local, axis=1))) - p.half[0]


def _scripted_actor(b: _Builder, spec: ActorSpec, route: RouteSpec) -> None:
    path = track(spec, route)
    b.actors.append(make_actor(spec.kind, b.inst(), path, b.rng, b.inst, vest=spec.vest, pose_kind=spec.pose))
