"""The richer yard: reproducible from its seed, every class in view, articulated persons, porous
vegetation, the truck's own body labelled and consistent with the self mask, reflectivity calibrated
to the real recordings' levels (calibration.yaml)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from ouster.sdk import core

from forksense.contracts.classes import CLASSES, class_id
from forksense.lidar.self_mask import EGO_INSTANCE, SelfMaskError, load_self_mask
from forksense.scenario import ActorSpec, Place, RouteSpec, Scenario, YardSpec
from services.ingest.sim import realism
from services.ingest.sim.people import POSES, draw_body, person_prims
from services.ingest.sim.scenery import tree
from services.ingest.sim.simulator import SimConfig, YardSimulator
from services.ingest.sim.yard import build_yard

SMALL = dict(rows=64, columns=1024)


def _signature(prims) -> list:
    return [(p.kind, p.cls, p.inst, p.half, p.material, p.pose.round(9).tobytes()) for p in prims]


def test_same_seed_same_yard_other_seed_other_yard():
    a = build_yard(Scenario(name="a", yard=YardSpec(seed=21)))
    b = build_yard(Scenario(name="b", yard=YardSpec(seed=21)))
    c = build_yard(Scenario(name="c", yard=YardSpec(seed=22)))
    assert _signature(a.static) == _signature(b.static)
    assert [_signature(x.prims_at(3.0)) for x in a.actors] == [_signature(x.prims_at(3.0)) for x in b.actors]
    np.testing.assert_array_equal(a.ground.grid, b.ground.grid)
    np.testing.assert_array_equal(a.ground.heights, b.ground.heights)
    assert _signature(a.static) != _signature(c.static)


@pytest.fixture(scope="module")
def frames():
    """A few noisy frames of both sensors over three yards (64 x 1024)."""
    out = []
    for seed in (3, 4, 5):
        sim = YardSimulator(SimConfig(**SMALL), seed)
        for t_s in (1.0, 5.0):
            out += [(sim, sim.render(s, t_s=t_s)) for s in sim.sensor_ids]
    return out


def test_every_class_is_in_view_over_a_few_frames(frames):
    seen = set()
    for _, scan in frames:
        seen |= set(np.unique(scan.labels[scan.range_mm > 0]).tolist())
    assert {c.id for c in CLASSES} <= seen  # 0: specks and mixed pixels


def test_reflectivity_is_at_the_real_recordings_levels(frames):
    """calibration.yaml: real p5/p50/p95 about 1/8/25 (all returns), ground median 5-14."""
    refl = np.concatenate([scan.reflectivity[scan.range_mm > 0] for _, scan in frames])
    p5, p50, p95 = np.percentile(refl, [5, 50, 95])
    assert 1 <= p5 <= 4 and 5 <= p50 <= 14 and 18 <= p95 <= 40, (p5, p50, p95)
    assert (refl > 100).mean() < 0.01  # retroreflectors: vest tape, beaded paint, bollard bands
    ground = np.concatenate(
        [scan.reflectivity[scan.labels == class_id("driveable_ground")] for _, scan in frames]
    )
    assert 5 <= np.median(ground) <= 16


def test_calibrated_distances_to_the_real_targets(frames):
    """The simulated all-returns reflectivity stays within a Wasserstein-1 of 5 of a sample drawn to
    the real recordings' percentiles (calibration.yaml: 1/3/8/14/25)."""
    refl = np.concatenate([scan.reflectivity[scan.range_mm > 0] for _, scan in frames]).astype(float)
    q = np.linspace(0, 1, 2001)
    target = np.interp(q, [0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0], [1, 1, 3, 8, 14, 25, 60])
    assert realism.wasserstein(refl, target) < 5.0
    assert realism.ks(refl, target) < 0.25


def test_truck_body_is_labelled_and_inside_the_self_mask(frames):
    mask = load_self_mask()
    for sim, scan in frames[:4]:
        ego = scan.instances == EGO_INSTANCE
        assert ego.sum() > 50  # the guard roof, mast and forks are in view
        assert np.all(scan.labels[ego] == class_id("forklift"))
        info = core.SensorInfo(sim.metadata[scan.sensor])
        xyz = core.XYZLut(info)(scan.range_mm).reshape(-1, 3)
        ext = sim.sensors[scan.sensor].extrinsics
        pts = xyz @ ext[:3, :3].T + ext[:3, 3]
        inside = mask.inside(pts, margin_m=0.1)  # range noise: a few cm
        valid = scan.range_mm.reshape(-1) > 0
        assert inside[ego.reshape(-1)].mean() > 0.99
        others = valid & ~ego.reshape(-1)
        assert inside[others].mean() < 0.01  # the world stays outside the truck's body


def test_ego_returns_can_be_left_out():
    cfg = SimConfig(**SMALL, ego_returns=False)
    scan = YardSimulator(cfg, 3).render("front", t_s=1.0)
    assert not (scan.instances == EGO_INSTANCE).any()


def test_bad_self_mask_fails_clearly(tmp_path):
    bad = tmp_path / "m.yaml"
    bad.write_text("parts: {roof: {box: [1, 0, 0, 1, 0, 1]}}\n")
    with pytest.raises(SelfMaskError, match=str(bad)):
        load_self_mask(bad)


@pytest.mark.parametrize("kind", POSES)
def test_persons_stand_on_the_ground_in_every_pose(kind):
    body = draw_body(np.random.default_rng(1), vest=True)
    prims = person_prims(body, 7, kind, phase=0.8)
    lows = [p.pose[2, 3] - _half_height(p) for p in prims]
    assert min(lows) == pytest.approx(0.0, abs=0.05)
    assert {p.cls for p in prims} <= {class_id("person"), class_id("object")}
    assert any(p.material.retro > 100 for p in prims)  # vest tape


def _half_height(p) -> float:
    """Vertical half extent of a primitive in any orientation."""
    r = np.abs(p.pose[2, :3])
    if p.kind == "box":
        return float(r @ np.asarray(p.half))
    return float(p.half[2] * r[2] + p.half[0] * math.hypot(r[0], r[1]))


def test_persons_are_articulated():
    body = draw_body(np.random.default_rng(2), vest=False)
    top = lambda ps: max(p.pose[2, 3] + _half_height(p) for p in ps)  # noqa: E731
    stand, crouch = person_prims(body, 1, "stand"), person_prims(body, 1, "crouch")
    assert top(crouch) < 0.8 * top(stand)
    a, b = person_prims(body, 1, "walk", 0.0), person_prims(body, 1, "walk", math.pi / 2)
    moved = [not np.allclose(p.pose, q.pose) for p, q in zip(a, b, strict=True)]
    assert sum(moved) >= 6  # legs and arms swing
    carry = person_prims(body, 1, "carry")
    assert any(p.cls == class_id("object") for p in carry)  # the carried box


def test_scripted_pose_and_crouching_person_is_rendered():
    route = RouteSpec(waypoints_m=[(-30.0, -2.0), (30.0, -2.0)])
    crouch = ActorSpec(kind="person", path=[Place(x_m=-24.0, y_m=-2.5)], pose="crouch", vest=True)
    scenario = Scenario(name="c", yard=YardSpec(seed=1, procedural=False), route=route, actors=[crouch])
    sim = YardSimulator(SimConfig(rows=128, columns=1024), 1, scenario)  # 5 cm tape bands: all beams
    person_parts = [p for p in sim.yard.static if p.cls == class_id("person")]  # standing: static
    assert person_parts and max(p.pose[2, 3] + _half_height(p) for p in person_parts) < 1.3  # crouched
    scan = sim.render("front", truck_pose=(-30.0, -2.0, 0.0), t_s=0.0)
    person = scan.labels == class_id("person")
    assert person.sum() > 20 and (scan.reflectivity[person] > 100).any()  # tape seen


def test_tree_crowns_are_porous():
    """Beams through a crown return from inside it over a depth, and some pass it to what is behind."""
    prims = tree(np.random.default_rng(5), 8.0, 0.0)
    route = RouteSpec(waypoints_m=[(0.0, 0.0), (1.0, 0.0)])
    scenario = Scenario(name="t", yard=YardSpec(seed=2, procedural=False), route=route)
    sim = YardSimulator(SimConfig(**SMALL), 2, scenario)
    sim.yard.static.extend(prims)
    from services.ingest.sim.raycast import make_caster

    sim.static_caster = make_caster("embree", sim.yard.static)
    sim._static_table = None
    scan = sim.render("front", truck_pose=(0.0, 0.0, 0.0), t_s=0.0)
    veg = (scan.labels == class_id("vegetation")) & (scan.range_mm > 0)
    r = scan.range_mm[veg] / 1000.0
    assert veg.sum() > 100 and np.percentile(r, 90) - np.percentile(r, 10) > 1.0
    behind = (scan.range_mm > 12_000) & (scan.labels != class_id("vegetation"))
    info = core.SensorInfo(sim.metadata["front"])
    d = lambda img: core.destagger(info, img)  # noqa: E731
    cols = np.flatnonzero(d(veg.astype(np.uint8)).any(axis=0))
    assert d(behind.astype(np.uint8))[:, cols].sum() > 0  # the wall beyond shows through the gaps


def test_shipped_pixel_masks_match_the_body(tmp_path):
    """deploy/config/self_mask/*.png are what `forksense sim self-mask` makes of self_mask.yaml."""
    import cv2

    from forksense.paths import REPO_ROOT
    from services.cli import main

    assert main(["sim", "self-mask", "--out", str(tmp_path)]) == 0
    for sensor in ("front", "rear_down"):
        name = f"{sensor}_128x2048.png"
        made = cv2.imread(str(tmp_path / name), cv2.IMREAD_GRAYSCALE)
        shipped = cv2.imread(str(REPO_ROOT / "deploy" / "config" / "self_mask" / name), cv2.IMREAD_GRAYSCALE)
        assert made.shape == (128, 2048) and 0.02 < (made > 0).mean() < 0.4
        np.testing.assert_array_equal(made, shipped)
