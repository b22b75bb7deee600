"""Shapes of the yard's things (persons, forklifts, cars, racks, pallets, ISO test pieces) and their motion.

Each shape is a list of primitives in the actor's own frame (origin on the ground, x along its heading);
`Actor.prims_at(t_s)` places it in the yard at time t. Persons swing their legs and arms while walking.
Sizes: persons about 0.5 m wide and 1.6-1.9 m tall; ISO 3691-4 test pieces 200 mm x 600 mm and
70 mm x 400 mm (docs/external.md, safety standards).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from forksense.contracts.classes import class_id
from services.ingest.sim.prims import Material, Prim, box, cyl, pose

VEST_TAPE = 210  # reflectivity of retroreflective vest tape


def person_parts(inst: int, rng: np.random.Generator, vest: bool) -> tuple[list[Prim], dict]:
    """A standing person at phase 0; the returned dict holds what `walk_pose` needs to swing the limbs."""
    cls = class_id("person")
    height = float(rng.uniform(1.6, 1.9))
    s = height / 1.8
    cloth = Material(float(rng.uniform(0.08, 0.6)))
    skin = Material(float(rng.uniform(0.3, 0.5)))
    hip, shoulder = 0.92 * s, 1.45 * s
    parts = [
        cyl(0, 0, hip, 0.19 * s, shoulder - hip, cls, inst, cloth),  # torso
        cyl(0, 0, shoulder + 0.05 * s, 0.1 * s, 0.25 * s, cls, inst, skin),  # head
    ]
    if vest:
        for z in (1.05 * s, 1.28 * s):
            parts.append(cyl(0, 0, z, 0.195 * s, 0.05, cls, inst, Material(0.5, VEST_TAPE)))
    limbs = {"hip": hip, "shoulder": shoulder, "s": s, "leg": Material(float(rng.uniform(0.05, 0.4)))}
    limbs["arm"] = cloth
    return parts, limbs


def limb_prims(limbs: dict, inst: int, phase: float) -> list[Prim]:
    """Legs and arms of a person, swung by the gait phase (radians)."""
    cls, s = class_id("person"), limbs["s"]
    swing = 0.45 * math.sin(phase)
    out = []
    for side, sign in ((0.1 * s, 1.0), (-0.1 * s, -1.0)):
        leg_len, arm_len = limbs["hip"], 0.62 * s
        # a limb hangs from its joint: centre half a length below it, rotated about the joint's y axis
        a = sign * swing
        out.append(_hanging(0.0, side, limbs["hip"], leg_len, 0.075 * s, a, cls, inst, limbs["leg"]))
        out.append(
            _hanging(0.0, 2.6 * side, limbs["shoulder"], arm_len, 0.05 * s, -a, cls, inst, limbs["arm"])
        )
    return out


def _hanging(x, y, z_joint, length, radius, angle, cls, inst, mat) -> Prim:
    cx = x - math.sin(angle) * length / 2
    cz = z_joint - math.cos(angle) * length / 2
    return Prim("cyl", pose(cx, y, cz, pitch=angle), (radius, radius, length / 2), cls, inst, mat)


def forklift_parts(inst: int, rng: np.random.Generator) -> list[Prim]:
    """A counterbalance forklift, forks towards +x: body, overhead guard, mast and forks."""
    cls = class_id("forklift")
    paint = Material(float(rng.uniform(0.3, 0.6)))
    dark = Material(0.06)
    steel = Material(0.25)
    forks_up = float(rng.uniform(0.05, 1.2))
    parts = [
        box(-0.2, 0, 0.15, 2.1, 1.1, 1.0, cls, inst, paint),  # chassis and counterweight
        box(-0.9, 0, 1.15, 0.5, 1.05, 0.25, cls, inst, paint),  # counterweight top
        box(-0.1, 0, 1.15, 0.5, 0.5, 0.35, cls, inst, dark),  # seat
        box(-0.2, 0, 2.1, 1.4, 1.05, 0.06, cls, inst, dark),  # overhead guard roof
        box(0.86, 0, 0.1, 0.12, 0.9, 2.3, cls, inst, steel),  # mast
        box(1.0, 0, forks_up, 0.06, 0.9, 0.5, cls, inst, steel),  # fork carriage
    ]
    for y in (-0.48, 0.48):
        parts.append(box(-0.85, y, 1.15, 0.06, 0.06, 0.95, cls, inst, dark))  # rear guard posts
        parts.append(box(0.6, y, 1.15, 0.06, 0.06, 0.95, cls, inst, dark))
    for y in (-0.3, 0.3):
        parts.append(box(1.6, y, forks_up, 1.15, 0.12, 0.05, cls, inst, steel))
    for x in (-0.9, 0.6):
        for y in (-0.45, 0.45):
            wheel = Prim("cyl", pose(x, y, 0.28, roll=math.pi / 2), (0.28, 0.28, 0.1), cls, inst, dark)
            parts.append(wheel)
    return parts


def car_parts(inst: int, rng: np.random.Generator) -> list[Prim]:
    """A passenger car, front towards +x: lower body, cabin, wheels."""
    cls = class_id("car")
    length, width = float(rng.uniform(3.9, 4.9)), float(rng.uniform(1.7, 1.9))
    paint = Material(float(rng.uniform(0.05, 0.7)))
    glass = Material(0.05)
    parts = [
        box(0, 0, 0.3, length, width, 0.75, cls, inst, paint),
        box(-0.15 * length, 0, 1.05, 0.55 * length, width - 0.15, 0.42, cls, inst, glass),
    ]
    for x in (-0.33 * length, 0.33 * length):
        for y in (-(width / 2 - 0.1), width / 2 - 0.1):
            parts.append(Prim("cyl", pose(x, y, 0.32, roll=math.pi / 2), (0.32, 0.32, 0.1), cls, inst, glass))
    return parts


def pallet_parts(inst: int, rng: np.random.Generator, z0: float = 0.0) -> list[Prim]:
    """A Euro pallet (1.2 x 0.8 m), usually with a load on it."""
    cls = class_id("object")
    wood = Material(float(rng.uniform(0.25, 0.5)))
    parts = [box(0, 0, z0, 1.2, 0.8, 0.144, cls, inst, wood)]
    if rng.random() < 0.8:
        h = float(rng.uniform(0.3, 1.3))
        parts.append(box(0, 0, z0 + 0.144, 1.15, 0.78, h, cls, inst, Material(float(rng.uniform(0.1, 0.8)))))
    return parts


def rack_parts(inst: int, rng: np.random.Generator, next_inst, bays: int = 4) -> list[Prim]:
    """An outdoor pallet rack row along x: uprights, beams on 2-3 levels, pallets on the beams."""
    cls = class_id("object")
    steel = Material(float(rng.uniform(0.2, 0.45)))
    bay, depth = 2.7, 1.1
    levels = [0.0] + [1.6 * k for k in range(1, int(rng.integers(2, 4)))]
    top = levels[-1] + 1.6
    length = bays * bay
    parts = []
    for k in range(bays + 1):
        for y in (-depth / 2, depth / 2):
            parts.append(box(-length / 2 + k * bay, y, 0, 0.1, 0.08, top, cls, inst, steel))
    for z in levels[1:]:
        for y in (-depth / 2, depth / 2):
            parts.append(box(0, y, z - 0.12, length, 0.05, 0.12, cls, inst, Material(0.3, 0)))
    for z in levels:
        for k in range(bays):
            for j in (-1, 1):
                if rng.random() < 0.7:
                    pallet = pallet_parts(next_inst(), rng, z)
                    shift = pose(-length / 2 + (k + 0.5) * bay + j * 0.65, 0, 0, yaw=math.pi / 2)
                    parts += [p.moved(shift) for p in pallet]
    return parts


def test_piece_parts(kind: str, inst: int) -> list[Prim]:
    """ISO 3691-4 test pieces, black (albedo 0.05 is the hard case), labelled as persons."""
    cls, mat = class_id("person"), Material(0.05)
    if kind == "test_piece_standing":
        return [cyl(0, 0, 0, 0.1, 0.6, cls, inst, mat)]
    if kind == "test_piece_leg":
        return [cyl(0, 0, 0, 0.035, 0.4, cls, inst, mat)]
    # lying: axis across the heading (local y), resting on the ground
    return [Prim("cyl", pose(0, 0, 0.1, roll=math.pi / 2), (0.1, 0.1, 0.3), cls, inst, mat)]


@dataclass
class Path2D:
    """A walk or drive: stand at points[0] until start_t_s, then follow the polyline at speed_mps."""

    points: list[tuple[float, float]]
    speed_mps: float = 0.0
    start_t_s: float = 0.0
    loop: bool = False
    yaw_rad: float | None = None

    def at(self, t_s: float) -> tuple[float, float, float, float]:
        """(x, y, yaw, distance travelled) at time t."""
        pts = self.points + ([self.points[0]] if self.loop and len(self.points) > 2 else [])
        if self.loop and len(self.points) == 2:
            pts = [self.points[0], self.points[1], self.points[0]]
        segs = [(a, b, math.dist(a, b)) for a, b in zip(pts[:-1], pts[1:], strict=True)]
        total = sum(s for _, _, s in segs)
        dist = max(0.0, t_s - self.start_t_s) * self.speed_mps
        s = dist % total if self.loop and total > 0 else min(dist, total)
        if not segs:
            yaw = self.yaw_rad or 0.0
            return (*pts[0], yaw, 0.0)
        for a, b, seg in segs:
            if s <= seg or (a, b, seg) == segs[-1]:
                f = 0.0 if seg == 0 else min(s / seg, 1.0)
                yaw = math.atan2(b[1] - a[1], b[0] - a[0]) if self.yaw_rad is None else self.yaw_rad
                moving = dist < total or self.loop
                return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), yaw, dist if moving else 0.0)
            s -= seg
        raise AssertionError("unreachable")


@dataclass
class Actor:
    """A thing in the yard: its shape in its own frame and its path (static things have one point)."""

    kind: str
    inst: int
    parts: list[Prim]
    path: Path2D
    limbs: dict | None = None  # persons only
    moving: bool = field(init=False)

    def __post_init__(self) -> None:
        self.moving = self.path.speed_mps > 0 and len(self.path.points) > 1

    def prims_at(self, t_s: float) -> list[Prim]:
        x, y, yaw, dist = self.path.at(t_s)
        parts = list(self.parts)
        if self.limbs is not None:
            stride = 1.4 * self.limbs["s"]  # one gait cycle per two steps
            parts += limb_prims(self.limbs, self.inst, 2 * math.pi * dist / stride)
        place = pose(x, y, 0.0, yaw)
        return [p.moved(place) for p in parts]


def make_actor(kind: str, inst: int, path: Path2D, rng: np.random.Generator, next_inst, vest=False) -> Actor:
    """An actor of a kind of forksense/scenario.py ActorKind."""
    limbs = None
    if kind == "person":
        parts, limbs = person_parts(inst, rng, vest)
    elif kind == "forklift":
        parts = forklift_parts(inst, rng)
    elif kind == "car":
        parts = car_parts(inst, rng)
    elif kind == "pallet":
        parts = pallet_parts(inst, rng)
    elif kind == "rack":
        parts = rack_parts(inst, rng, next_inst)
    elif kind.startswith("test_piece"):
        parts = test_piece_parts(kind, inst)
    else:
        raise ValueError(f"unknown actor kind {kind!r}")
    return Actor(kind, inst, parts, path, limbs)
