"""Articulated persons: a skeleton of hips, knees, shoulders and elbows posed as walking, standing,
crouching, carrying, bending or kneeling, clothed in cylinders and boxes, optionally in a hi-vis vest.

Joint angles are in the body's sagittal plane, measured from straight down, positive forwards (x is the
person's heading, z up, origin on the ground under the pelvis). The pelvis height follows from the legs:
the lowest foot (or a kneeling knee) touches the ground. All parts are class person except a carried
box (object). The vest is fluorescent fabric (bright diffuse) with two retroreflective tape bands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from forksense.contracts.classes import class_id
from services.ingest.sim.materials import material
from services.ingest.sim.prims import Material, Prim, oriented_box, pose, segment

POSES = ("stand", "walk", "crouch", "carry", "bend", "kneel", "sit")


@dataclass(frozen=True)
class Body:
    s: float  # height / 1.8 m
    shirt: Material
    trousers: Material
    skin: Material
    vest: Material | None
    tape: Material | None
    load: Material


def draw_body(rng: np.random.Generator, vest: bool) -> Body:
    s = float(rng.uniform(1.55, 1.95)) / 1.8
    return Body(
        s,
        material("cloth", rng),
        material("cloth", rng),
        material("skin", rng),
        material("vest", rng) if vest else None,
        material("vest_tape", rng) if vest else None,
        material("cardboard", rng),
    )


def joint_angles(kind: str, phase: float) -> dict[str, float]:
    """Hip/knee flexion per leg, torso lean, shoulder and elbow per arm (radians) of a pose."""
    sw = math.sin(phase)
    if kind in ("walk", "carry"):
        amp = 0.42 if kind == "walk" else 0.3
        knee = lambda ph: 0.1 + 0.55 * max(0.0, -math.cos(ph))  # noqa: E731  the swing leg bends
        arms = (-0.35 * sw, 0.3, 0.35 * sw, 0.3) if kind == "walk" else (0.45, 1.2, 0.45, 1.2)
        return dict(hl=amp * sw, kl=knee(phase), hr=-amp * sw, kr=knee(phase + math.pi), lean=0.08,
                    sl=arms[0], el=arms[1], sr=arms[2], er=arms[3])  # fmt: skip
    table = {
        "stand": dict(hl=0.02, kl=0.05, hr=-0.02, kr=0.05, lean=0.02, sl=0.05, el=0.25, sr=0.1, er=0.35),
        "crouch": dict(hl=1.7, kl=2.3, hr=1.6, kr=2.2, lean=0.55, sl=0.7, el=0.7, sr=0.6, er=0.9),
        "bend": dict(hl=0.15, kl=0.15, hr=0.15, kr=0.15, lean=1.25, sl=1.25, el=0.1, sr=1.1, er=0.2),
        "sit": dict(hl=1.5, kl=1.5, hr=1.45, kr=1.4, lean=0.1, sl=0.6, el=0.8, sr=0.6, er=0.8),
        "kneel": dict(hl=1.45, kl=1.55, hr=0.0, kr=1.5, lean=0.15, sl=0.5, el=0.9, sr=0.4, er=0.8),
    }
    return table[kind]


def _dir(angle: float) -> np.ndarray:
    return np.array([math.sin(angle), 0.0, -math.cos(angle)])


def _legs(b: Body, a: dict[str, float], cls: int, inst: int, hip_z: float) -> list[Prim]:
    s, out = b.s, []
    for y, hip, knee in ((0.1 * s, a["hl"], a["kl"]), (-0.1 * s, a["hr"], a["kr"])):
        h = np.array([0.0, y, hip_z])
        k = h + 0.45 * s * _dir(hip)
        ankle = k + 0.43 * s * _dir(hip - knee)
        out.append(segment(h, k, 0.08 * s, cls, inst, b.trousers))
        out.append(segment(k, ankle, 0.06 * s, cls, inst, b.trousers))
        foot = pose(ankle[0] + 0.07 * s, y, ankle[2] - 0.02 * s)
        out.append(oriented_box(foot, 0.26 * s, 0.1 * s, 0.08 * s, cls, inst, b.trousers))
    return out


def _hip_height(b: Body, a: dict[str, float]) -> float:
    """Pelvis height so that the lowest foot sole (or kneeling knee) rests on the ground."""
    s, lows = b.s, []
    for hip, knee in ((a["hl"], a["kl"]), (a["hr"], a["kr"])):
        k = 0.45 * s * _dir(hip)
        ankle = k + 0.43 * s * _dir(hip - knee)
        lows += [k[2] - 0.06 * s, ankle[2] - 0.06 * s]
    return -min(lows)


def _torso(b: Body, a: dict[str, float], cls: int, inst: int, hip_z: float) -> tuple[list[Prim], np.ndarray]:
    """Torso (vest and tape bands if worn) and head; returns the shoulder centre too."""
    s, lean = b.s, a["lean"]
    up = np.array([math.sin(lean), 0.0, math.cos(lean)])
    pelvis = np.array([0.0, 0.0, hip_z])
    length = 0.55 * s
    centre = pelvis + up * (length / 2 - 0.06 * s)
    body_pose = pose(*centre, pitch=lean)
    out = [oriented_box(body_pose, 0.24 * s, 0.38 * s, length, cls, inst, b.vest or b.shirt)]
    if b.tape is not None:
        for f in (0.32, 0.58):
            band = pose(*(pelvis + up * (f * length)), pitch=lean)
            out.append(oriented_box(band, 0.24 * s + 0.012, 0.38 * s + 0.012, 0.05, cls, inst, b.tape))
    shoulder = pelvis + up * (length - 0.08 * s)
    neck = shoulder + up * 0.1 * s
    out.append(segment(neck, neck + up * 0.24 * s, 0.1 * s, cls, inst, b.skin))
    return out, shoulder


def _arms(b: Body, a: dict[str, float], cls: int, inst: int, shoulder: np.ndarray) -> tuple[list[Prim], list]:
    s, out, wrists = b.s, [], []
    for y, sh, el in ((0.21 * s, a["sl"], a["el"]), (-0.21 * s, a["sr"], a["er"])):
        j = shoulder + np.array([0.0, y, 0.0])
        elbow = j + 0.3 * s * _dir(sh)
        wrist = elbow + 0.33 * s * _dir(sh + el)
        out.append(segment(j, elbow, 0.05 * s, cls, inst, b.shirt))
        out.append(segment(elbow, wrist, 0.042 * s, cls, inst, b.skin))
        wrists.append(wrist)
    return out, wrists


def person_prims(b: Body, inst: int, kind: str, phase: float = 0.0) -> list[Prim]:
    """The posed person in its own frame (x forward, origin on the ground)."""
    if kind not in POSES:
        raise ValueError(f"unknown person pose {kind!r} (one of {', '.join(POSES)})")
    cls = class_id("person")
    a = joint_angles(kind, phase)
    hip_z = _hip_height(b, a)
    torso, shoulder = _torso(b, a, cls, inst, hip_z)
    arms, wrists = _arms(b, a, cls, inst, shoulder)
    out = torso + _legs(b, a, cls, inst, hip_z) + arms
    if kind == "carry":  # a box held in front, between the hands
        c = (wrists[0] + wrists[1]) / 2 + np.array([0.12 * b.s, 0.0, 0.1 * b.s])
        out.append(oriented_box(pose(*c), 0.3, 0.45, 0.32, class_id("object"), inst, b.load))
    return out
