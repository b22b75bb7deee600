"""Standing scenery of the yard: vegetation, fences, poles, barrels, pallet stacks, loading docks, ramps.

Every function returns primitives in the yard frame with their class from the class table:
trees, bushes and hedges are vegetation (trunk, branches and a crown of many small leaf clumps, so the
crown is porous: beams pass through the gaps and return from inside it, as real crowns do); fences and
dock faces are building; poles, bollards, barrels and pallet stacks are object; dock tops are
other_ground (raised ground) and ramps driveable_ground. Sizes are drawn from the generator given.
"""

from __future__ import annotations

import math

import numpy as np

from forksense.contracts.classes import class_id
from services.ingest.sim.materials import material
from services.ingest.sim.prims import Prim, box, cyl, oriented_box, pose, segment


def _u(rng: np.random.Generator, a: float, b: float) -> float:
    return float(rng.uniform(a, b))


def _clumps(rng, centre, radii, n: int, size: tuple[float, float], shell: float, mat, cls) -> list[Prim]:
    """n leaf clumps (small randomly turned boxes) in an ellipsoid, denser towards its outer shell."""
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(shell, 1.0, n) ** 0.5
    pts = np.asarray(centre) + d * r[:, None] * np.asarray(radii)
    out = []
    for p in pts:
        s = _u(rng, *size)
        turn = pose(*p, yaw=_u(rng, 0, math.pi), pitch=_u(rng, -0.6, 0.6), roll=_u(rng, -0.6, 0.6))
        out.append(oriented_box(turn, s, s * _u(rng, 0.6, 1.0), s * _u(rng, 0.4, 0.8), cls, 0, mat))
    return out


def tree(rng: np.random.Generator, x: float, y: float, z0: float = 0.0) -> list[Prim]:
    """A broadleaf or conifer tree: trunk, a few branches, a crown of 40-160 leaf clumps."""
    veg = class_id("vegetation")
    bark, leaves = material("bark", rng), material("leaves", rng)
    trunk_h, trunk_r = _u(rng, 1.5, 3.5), _u(rng, 0.1, 0.3)
    radius, half_h = _u(rng, 1.2, 3.0), _u(rng, 1.0, 2.5)
    top = z0 + trunk_h + half_h
    out = [cyl(x, y, z0, trunk_r, trunk_h + half_h, veg, 0, bark)]
    for _ in range(int(rng.integers(3, 7))):
        a, up = _u(rng, 0, 2 * math.pi), _u(rng, 0.4, 1.2)
        start = (x, y, z0 + trunk_h * _u(rng, 0.8, 1.1))
        end = (x + radius * 0.7 * math.cos(a), y + radius * 0.7 * math.sin(a), start[2] + up)
        out.append(segment(start, end, trunk_r * 0.35, veg, 0, bark))
    n = int(np.clip(18 * radius * half_h, 40, 160))
    if rng.random() < 0.3:  # conifer: a narrow, tall crown
        radii = (radius * 0.6, radius * 0.6, half_h * 1.4)
    else:
        radii = (radius, radius, half_h)
    return out + _clumps(rng, (x, y, top), radii, n, (0.2, 0.5), 0.3, leaves, veg)


def bush(rng: np.random.Generator, x: float, y: float, z0: float = 0.0) -> list[Prim]:
    """A bush: 12-40 leaf clumps in a flattened half-ellipsoid on the ground."""
    veg, leaves = class_id("vegetation"), material("leaves", rng)
    r, h = _u(rng, 0.4, 1.3), _u(rng, 0.4, 1.2)
    n = int(np.clip(25 * r * h, 12, 40))
    clumps = _clumps(rng, (x, y, z0 + h * 0.45), (r, r, h * 0.55), n, (0.15, 0.35), 0.0, leaves, veg)
    return [c for c in clumps if c.pose[2, 3] > z0 + 0.05]


def hedge(
    rng: np.random.Generator, a: tuple[float, float], b: tuple[float, float], z0: float = 0.0
) -> list[Prim]:
    """A hedge row from a to b: leaf clumps every ~0.35 m in two staggered rows, 0.8-1.8 m high."""
    veg, leaves = class_id("vegetation"), material("leaves", rng)
    h = _u(rng, 0.8, 1.8)
    length = math.dist(a, b)
    n = max(2, int(length / 0.35))
    out = []
    for f in np.linspace(0, 1, n):
        c = (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]))
        out += _clumps(rng, (*c, z0 + h / 2), (0.35, 0.35, h / 2), 3, (0.2, 0.4), 0.2, leaves, veg)
    return out


def fence(
    rng: np.random.Generator, a: tuple[float, float], b: tuple[float, float], z0: float = 0.0
) -> list[Prim]:
    """A wire-mesh fence: posts every ~2.8 m, top and bottom rails, horizontal and vertical wires."""
    cls, steel = class_id("building"), material("painted_steel", rng)
    h, length = _u(rng, 1.8, 2.4), math.dist(a, b)
    ux, uy = (b[0] - a[0]) / length, (b[1] - a[1]) / length
    n_posts = max(2, int(length / 2.8) + 1)
    out = []
    for f in np.linspace(0, length, n_posts):
        out.append(cyl(a[0] + ux * f, a[1] + uy * f, z0, 0.03, h, cls, 0, steel))
    for z in (z0 + 0.1, z0 + h - 0.05):
        out.append(segment((*a, z), (*b, z), 0.02, cls, 0, steel))
    for z in np.arange(z0 + 0.35, z0 + h - 0.2, 0.3):  # wires: the beams' footprint makes them visible
        out.append(segment((*a, z), (*b, z), 0.006, cls, 0, steel))
    for f in np.arange(0.6, length - 0.3, 0.6):
        p = (a[0] + ux * f, a[1] + uy * f)
        out.append(segment((*p, z0 + 0.1), (*p, z0 + h - 0.05), 0.006, cls, 0, steel))
    return out


def light_pole(rng: np.random.Generator, x: float, y: float, facing: float) -> list[Prim]:
    """A lamp post 6-9 m with an arm and a lamp head towards `facing` (radians)."""
    cls, steel = class_id("object"), material("steel", rng)
    h = _u(rng, 6.0, 9.0)
    ex, ey = x + 1.2 * math.cos(facing), y + 1.2 * math.sin(facing)
    return [
        cyl(x, y, 0, 0.15, 0.5, cls, 0, material("concrete", rng)),  # footing
        cyl(x, y, 0.5, 0.08, h - 0.5, cls, 0, steel),
        segment((x, y, h - 0.2), (ex, ey, h + 0.1), 0.04, cls, 0, steel),
        box(ex, ey, h - 0.05, 0.6, 0.25, 0.12, cls, 0, steel, yaw=facing),
    ]


def bollard(rng: np.random.Generator, x: float, y: float, inst: int) -> list[Prim]:
    """A yellow steel bollard with a reflective band."""
    cls = class_id("object")
    h = _u(rng, 0.9, 1.2)
    return [
        cyl(x, y, 0, 0.1, h, cls, inst, material("painted_steel", rng)),
        cyl(x, y, h - 0.2, 0.102, 0.08, cls, inst, material("sign", rng)),
    ]


def barrels(rng: np.random.Generator, x: float, y: float, next_inst) -> list[Prim]:
    """2-6 standing 200 l drums, each its own instance."""
    cls = class_id("object")
    out = []
    for k in range(int(rng.integers(2, 7))):
        bx, by = x + 0.62 * (k % 3), y + 0.62 * (k // 3)
        mat = material("plastic" if rng.random() < 0.5 else "painted_steel", rng)
        out.append(cyl(bx, by, 0, 0.29, 0.88, cls, next_inst(), mat))
    return out


def pallet_stack(rng: np.random.Generator, x: float, y: float, yaw: float, inst: int) -> list[Prim]:
    """A stack of 3-14 empty Euro pallets (deck boards and gaps read as stripes)."""
    cls, wood = class_id("object"), material("wood", rng)
    out = []
    for k in range(int(rng.integers(3, 15))):
        z = 0.144 * k
        out.append(box(x, y, z + 0.1, 1.2, 0.8, 0.044, cls, inst, wood, yaw=yaw))  # top deck
        for off in (-0.5, 0.0, 0.5):  # blocks
            c, s = math.cos(yaw), math.sin(yaw)
            out.append(box(x + c * off, y + s * off, z, 0.14, 0.8, 0.1, cls, inst, wood, yaw=yaw))
    return out


def loading_dock(rng: np.random.Generator, x0: float, x1: float, y_face: float, side: int) -> list[Prim]:
    """A dock platform along a building face at y_face, towards -side * y, with a ramp down at one end.

    The platform's front is building, its top a thin slab of other_ground (raised ground), the ramp
    driveable_ground; black rubber bumpers on the front.
    """
    h, depth = _u(rng, 1.0, 1.3), _u(rng, 2.5, 4.0)
    bld, other = class_id("building"), class_id("other_ground")
    concrete = material("concrete", rng)
    yc = y_face - side * depth / 2
    out = [
        box((x0 + x1) / 2, yc, 0, x1 - x0, depth, h - 0.02, bld, 0, concrete),
        box((x0 + x1) / 2, yc, h - 0.02, x1 - x0, depth, 0.02, other, 0, concrete),
    ]
    for bx in np.arange(x0 + 1.5, x1 - 1.0, 3.5):
        out.append(
            box(bx, y_face - side * (depth + 0.05), h - 0.5, 0.25, 0.1, 0.3, bld, 0, material("tyre", rng))
        )
    length = h / math.tan(math.radians(_u(rng, 6, 10)))
    out.append(ramp(x0 - length / 2, yc, math.pi, length, depth, h, concrete))  # high end at x0
    return out


def ramp(x: float, y: float, yaw: float, length: float, width: float, rise: float, mat) -> Prim:
    """A ramp centred at (x, y) rising by `rise` over `length` towards -yaw (its high end at -x)."""
    slope = math.atan2(rise, length)
    thick = 0.3
    along = math.hypot(length, rise)
    # the slab's top face runs from the ground at +x to `rise` at -x
    cz = rise / 2 - (thick / 2) * math.cos(slope)
    p = pose(x, y, cz, yaw=yaw, pitch=slope)
    return oriented_box(p, along, width, thick, class_id("driveable_ground"), 0, mat)


def embankment(x0: float, x1: float, y_foot: float, side: int, rise: float, run: float, mat) -> Prim:
    """A grassed slope from y_foot rising by `rise` over `run` away from the yard (side -1: south)."""
    slope = math.atan2(rise, run)
    along, thick = math.hypot(run, rise), 0.5
    yc = y_foot + side * run / 2
    cz = rise / 2 - (thick / 2) * math.cos(slope)
    p = pose((x0 + x1) / 2, yc, cz, roll=side * slope)
    return oriented_box(p, x1 - x0, along, thick, class_id("other_ground"), 0, mat)
