"""Shapes of the yard's things (persons, forklifts, cars, racks, pallets, ISO test pieces) and their motion.

Each shape is a list of primitives in the actor's own frame (origin on the ground, x along its heading);
`Actor.prims_at(t_s)` places it in the yard at time t. Persons are articulated (people.py): they walk,
stand, crouch, carry, bend or kneel. Forklifts have masts, forks at random heights, often a load and a
driver; cars have glass cabins and mirrors. Materials are drawn from calibration.yaml (materials.py).
Sizes: persons about 0.5 m wide and 1.6-1.9 m tall; ISO 3691-4 test pieces 200 mm x 600 mm and
70 mm x 400 mm (docs/external.md, safety standards).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from forksense.contracts.classes import class_id
from forksense.scenario import Path2D
from services.ingest.sim.materials import material
from services.ingest.sim.people import Body, draw_body, person_prims
from services.ingest.sim.prims import Material, Prim, box, cyl, pose, segment


def forklift_parts(inst: int, rng: np.random.Generator, next_inst=None) -> list[Prim]:
    """A counterbalance forklift, forks towards +x: chassis, counterweight, overhead guard on four posts,
    a two-rail mast (extended when the forks are high), carriage, two tines at a random height, wheels;
    often a driver (person) and a load on the forks (a loaded pallet, object)."""
    cls = class_id("forklift")
    paint, dark, steel = material("painted_steel", rng), material("tyre", rng), material("steel", rng)
    forks = float(rng.choice([0.05, 0.1, 0.2])) if rng.random() < 0.6 else float(rng.uniform(0.3, 2.8))
    mast_h = max(2.2, forks + 0.9)
    parts = [
        box(-0.25, 0, 0.15, 2.0, 1.1, 0.9, cls, inst, paint),  # chassis
        box(-1.05, 0, 0.2, 0.45, 1.1, 1.0, cls, inst, paint),  # counterweight
        box(-0.15, 0, 1.05, 0.45, 0.5, 0.4, cls, inst, dark),  # seat
        segment((0.45, 0, 1.05), (0.3, 0, 1.35), 0.02, cls, inst, dark),  # steering column
    ]
    for x in np.linspace(-0.85, 0.55, 4):  # overhead guard: slats over two beams
        parts.append(box(float(x), 0, 2.08, 0.1, 1.0, 0.04, cls, inst, dark))
    for y in (-0.48, 0.48):
        parts.append(box(-0.15, y, 2.06, 1.5, 0.06, 0.06, cls, inst, dark))
        parts.append(segment((-0.85, y, 1.05), (-0.85, y, 2.1), 0.03, cls, inst, dark))
        parts.append(segment((0.5, y, 1.05), (0.7, y, 2.1), 0.03, cls, inst, dark))
        parts.append(box(0.9, y * 0.8, 0.1, 0.1, 0.08, mast_h, cls, inst, steel))  # mast rail
    for z in (0.4, mast_h - 0.1):
        parts.append(box(0.9, 0, z, 0.08, 0.78, 0.1, cls, inst, steel))  # mast cross members
    parts.append(box(1.0, 0, forks, 0.05, 1.0, 0.55, cls, inst, steel))  # carriage
    for y in (-0.3, 0.3):
        parts.append(box(1.62, y, forks, 1.15, 0.12, 0.05, cls, inst, steel))  # tines
        parts.append(box(1.05, y, forks, 0.05, 0.12, 0.7, cls, inst, steel))  # shanks
    for x, r in ((-0.9, 0.27), (0.55, 0.33)):
        for y in (-0.45, 0.45):
            parts.append(Prim("cyl", pose(x, y, r, roll=math.pi / 2), (r, r, 0.1), cls, inst, dark))
    if next_inst is not None and rng.random() < 0.5:  # a load on the forks
        load = [p.moved(pose(1.65, 0, 0, yaw=0.0)) for p in pallet_parts(next_inst(), rng, forks + 0.05)]
        parts += load
    return parts


def forklift_driver(inst: int, rng: np.random.Generator) -> list[Prim]:
    """A seated driver (class person) for a forklift's seat."""
    body = draw_body(rng, vest=rng.random() < 0.5)
    return [p.moved(pose(-0.25, 0, 0.72)) for p in person_prims(body, inst, "sit")]


def car_parts(inst: int, rng: np.random.Generator) -> list[Prim]:
    """A passenger car or van, front towards +x: body, bonnet, cabin with dark glass, mirrors, wheels."""
    cls = class_id("car")
    van = rng.random() < 0.25
    length, width = float(rng.uniform(3.9, 4.9)), float(rng.uniform(1.7, 1.95))
    paint, glass, tyre = material("car_paint", rng), material("glass", rng), material("tyre", rng)
    roof = 1.9 if van else float(rng.uniform(1.4, 1.55))
    cabin_len = 0.75 * length if van else 0.5 * length
    cabin_x = length / 2 - 0.2 - cabin_len / 2 - (0.0 if van else 0.25 * length - 0.1)
    parts = [
        box(-0.05 * length, 0, 0.25, 0.9 * length, width, 0.55, cls, inst, paint),  # lower body
        box(0.4 * length, 0, 0.25, 0.2 * length, width - 0.1, 0.45, cls, inst, paint),  # nose
        box(cabin_x, 0, 0.8, cabin_len, width - 0.12, roof - 0.85, cls, inst, glass),  # windows
        box(cabin_x, 0, roof - 0.06, cabin_len - 0.1, width - 0.15, 0.06, cls, inst, paint),  # roof
    ]
    for y in (-(width / 2 + 0.08), width / 2 + 0.08):  # mirrors
        parts.append(box(cabin_x + cabin_len / 2, y, 0.95, 0.1, 0.16, 0.12, cls, inst, paint))
    for x in (-0.33 * length, 0.33 * length):
        for y in (-(width / 2 - 0.12), width / 2 - 0.12):
            parts.append(Prim("cyl", pose(x, y, 0.32, roll=math.pi / 2), (0.32, 0.32, 0.11), cls, inst, tyre))
    return parts


def pallet_parts(inst: int, rng: np.random.Generator, z0: float = 0.0) -> list[Prim]:
    """A Euro pallet (1.2 x 0.8 m), usually with a load on it."""
    cls = class_id("object")
    wood = material("wood", rng)
    parts = [box(0, 0, z0 + 0.1, 1.2, 0.8, 0.044, cls, inst, wood)]  # top deck on three blocks
    for x in (-0.5, 0.0, 0.5):
        parts.append(box(x, 0, z0, 0.14, 0.8, 0.1, cls, inst, wood))
    if rng.random() < 0.8:
        h = float(rng.uniform(0.3, 1.4))
        if rng.random() < 0.5:  # a wrapped load
            parts.append(box(0, 0, z0 + 0.144, 1.15, 0.78, h, cls, inst, material("wrap", rng)))
        else:  # stacked cartons, 2 x 2 per layer
            n, ch = max(1, int(h / 0.35)), h / max(1, int(h / 0.35))
            for k in range(n):
                for dx in (-0.29, 0.29):
                    for dy in (-0.2, 0.2):
                        c = box(
                            dx,
                            dy,
                            z0 + 0.144 + k * ch,
                            0.56,
                            0.38,
                            ch - 0.01,
                            cls,
                            inst,
                            material("cardboard", rng),
                        )
                        parts.append(c)
    return parts


def rack_parts(inst: int, rng: np.random.Generator, next_inst, bays: int = 4) -> list[Prim]:
    """An outdoor pallet rack row along x: uprights, beams on 2-3 levels, pallets on the beams."""
    cls = class_id("object")
    steel = material("painted_steel", rng)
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
            parts.append(box(0, y, z - 0.12, length, 0.05, 0.12, cls, inst, steel))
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
class Actor:
    """A thing in the yard: its shape in its own frame and its path (static things have one point).

    Persons carry a Body and a pose name instead of fixed parts: `prims_at` poses them each frame
    (a walking or carrying person's gait phase follows the distance walked)."""

    kind: str
    inst: int
    parts: list[Prim]
    path: Path2D
    body: Body | None = None  # persons only
    pose_kind: str = "stand"
    moving: bool = field(init=False)

    def __post_init__(self) -> None:
        self.moving = self.path.speed_mps > 0 and len(self.path.points) > 1

    def local_prims(self, dist_m: float = 0.0) -> list[Prim]:
        """The shape in the actor's own frame after walking dist_m (persons' gait phase)."""
        if self.body is None:
            return list(self.parts)
        stride = 1.4 * self.body.s  # one gait cycle per two steps
        return self.parts + person_prims(self.body, self.inst, self.pose_kind, 2 * math.pi * dist_m / stride)

    def prims_at(self, t_s: float) -> list[Prim]:
        if not self.moving and getattr(self, "_standing", None) is not None:
            return list(self._standing)  # a standing thing is the same at any time
        x, y, yaw, dist = self.path.at(t_s)
        place = pose(x, y, 0.0, yaw)
        out = [p.moved(place) for p in self.local_prims(dist)]
        if not self.moving:
            self._standing = out
        return list(out)


def make_actor(
    kind: str, inst: int, path: Path2D, rng: np.random.Generator, next_inst, vest=False, pose_kind=None
) -> Actor:
    """An actor of a kind of forksense/scenario.py ActorKind; persons walk when they move, else stand
    (or take the pose given: forksense/scenario.py PersonPose)."""
    if kind == "person":
        moving = path.speed_mps > 0 and len(path.points) > 1
        chosen = pose_kind or ("walk" if moving else "stand")
        return Actor(kind, inst, [], path, draw_body(rng, vest), chosen)
    if kind == "forklift":
        parts = forklift_parts(inst, rng, next_inst)
        if path.speed_mps > 0 or rng.random() < 0.3:
            parts += forklift_driver(next_inst(), rng)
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
    return Actor(kind, inst, parts, path)
