"""Yard simulator scans agree with the scene: labels with geometry, XYZLut with hit points, the two
ray casters with each other, the return model with the datasheet figures. Reduced resolution (32 x 512).
"""

from __future__ import annotations

import numpy as np
import pytest
from ouster.sdk import core

from forksense.contracts.classes import class_id
from forksense.scenario import ActorSpec, Place, RouteSpec, Scenario, YardSpec
from services.ingest.sim.simulator import SimConfig, YardSimulator

POSE = (-20.0, -2.0, 0.15)  # an externally supplied truck pose, slightly turned


def _scenario() -> Scenario:
    """A procedural yard with persons and test pieces placed right in front of the truck."""
    near = [
        ActorSpec(kind="person", path=[Place(x_m=-14.0, y_m=-1.0)], vest=True),
        ActorSpec(kind="person", path=[Place(x_m=-16.0, y_m=2.5), Place(x_m=-16.0, y_m=-6)], speed_mps=1.4),
        ActorSpec(kind="person", path=[Place(x_m=-25.0, y_m=-3.0)]),  # behind: the rear_down sensor
        ActorSpec(kind="test_piece_standing", path=[Place(x_m=-12.0, y_m=-2.5)]),
        ActorSpec(kind="test_piece_lying", path=[Place(x_m=-13.0, y_m=-3.5)]),
    ]
    route = RouteSpec(waypoints_m=[(-30.0, -2.0), (30.0, -2.0)], planned_speed_mps=1.5)
    return Scenario(name="geometry", yard=YardSpec(seed=4), route=route, actors=near)


def _sim(backend="embree", noise=False, seed=1) -> YardSimulator:
    return YardSimulator(SimConfig(rows=32, columns=512, backend=backend, noise=noise), seed, _scenario())


@pytest.fixture(scope="module")
def exact():
    """Noise-free scans of the numpy (exact) caster, both sensors, at t = 2 s."""
    sim = _sim("numpy")
    return sim, {s: sim.render(s, truck_pose=POSE, t_s=2.0) for s in sim.sensor_ids}


def _yard_points(sim: YardSimulator, scan) -> np.ndarray:
    info = core.SensorInfo(sim.metadata[scan.sensor])
    xyz = core.XYZLut(info)(scan.range_mm).reshape(-1, 3)
    t = sim.sensor_to_yard(scan.sensor, POSE)
    return xyz @ t[:3, :3].T + t[:3, 3]


def _distance_to_prims(points: np.ndarray, prims) -> np.ndarray:
    """Unsigned distance to the nearest surface (0 inside), written independently of the casters."""
    best = np.full(len(points), np.inf)
    for p in prims:
        local = (points - p.pose[:3, 3]) @ p.pose[:3, :3]
        if p.kind == "box":
            gap = np.abs(local) - np.asarray(p.half)
            d = np.linalg.norm(np.maximum(gap, 0), axis=1)
        else:
            radial = np.linalg.norm(local[:, :2], axis=1) - p.half[0]
            axial = np.abs(local[:, 2]) - p.half[2]
            d = np.hypot(np.maximum(radial, 0), np.maximum(axial, 0))
        best = np.minimum(best, d)
    return best


def _prims_at(sim: YardSimulator, t_s: float, cls: int):
    moving = [p for a in sim.yard.actors for p in a.prims_at(t_s)]
    return [p for p in sim.yard.static + moving if p.cls == cls]


def test_person_pixels_lie_on_person_primitives(exact):
    sim, scans = exact
    person = class_id("person")
    total = 0
    for scan in scans.values():
        mask = (scan.labels == person).reshape(-1)
        total += int(mask.sum())
        d = _distance_to_prims(_yard_points(sim, scan)[mask], _prims_at(sim, 2.0, person))
        assert d.max() < 1e-3  # range rounding to 1 mm is all
    assert total > 20


def test_ground_and_lane_marking_pixels_lie_on_the_terrain(exact):
    """Ground returns lie on the height field plus the material's texture (a few mm on asphalt)."""
    sim, scans = exact
    g = sim.yard.ground
    for scan in scans.values():
        pts = _yard_points(sim, scan)
        labels = scan.labels.reshape(-1)
        for name in ("driveable_ground", "lane_marking"):
            p = pts[labels == class_id(name)]
            ground = p[:, 2] < 0.2  # ramps and dock tops are primitives (not the height field)
            assert ground.sum() > 10, name
            h = g.height(p[ground, 0], p[ground, 1])[0]
            assert np.abs(p[ground, 2] - h).max() < 0.012, name
            assert np.abs(h).max() < 0.1  # gentle: a few cm of undulation, potholes under 10 cm


def test_lane_paint_reads_brighter_than_asphalt():
    scan = _sim(noise=True).render("front", truck_pose=POSE, t_s=2.0)
    lane = scan.labels == class_id("lane_marking")
    asphalt = scan.labels == class_id("driveable_ground")
    assert lane.sum() > 10 and asphalt.sum() > 100
    assert np.median(scan.reflectivity[lane]) > 2 * np.median(scan.reflectivity[asphalt])
    assert np.percentile(scan.reflectivity[asphalt], 99) <= 100  # diffuse: never retroreflective


def test_no_return_under_half_a_metre_and_labels_only_on_returns():
    sim = _sim(noise=True)
    for sensor in sim.sensor_ids:
        scan = sim.render(sensor, truck_pose=POSE, t_s=1.0)
        valid = scan.range_mm > 0
        assert scan.range_mm[valid].min() >= 500
        assert not scan.labels[~valid].any() and not scan.instances[~valid].any()
        assert 0.15 < valid.mean() < 0.8  # much of the sky and the truck's own roof give nothing


def test_noisy_person_pixels_stay_near_person_primitives():
    sim = _sim(noise=True)
    person = class_id("person")
    scan = sim.render("front", truck_pose=POSE, t_s=2.0)
    mask = (scan.labels == person).reshape(-1)
    d = _distance_to_prims(_yard_points(sim, scan)[mask], _prims_at(sim, 2.0, person))
    assert mask.sum() > 10 and np.median(d) < 0.03 and d.max() < 0.5


def test_embree_and_numpy_casters_agree(exact):
    sim_np, scans_np = exact
    sim_em = _sim("embree")
    for sensor, ref in scans_np.items():
        scan = sim_em.render(sensor, truck_pose=POSE, t_s=2.0)
        both = (scan.range_mm > 0) & (ref.range_mm > 0)
        assert (scan.labels == ref.labels).mean() > 0.995
        diff_mm = np.abs(scan.range_mm[both].astype(np.int64) - ref.range_mm[both].astype(np.int64))
        # embree sees cylinders as polygons (2 mm chord error, more at grazing incidence)
        assert np.mean(diff_mm <= 3) > 0.99 and np.mean(diff_mm <= 20) > 0.999
        assert ((scan.range_mm > 0) == (ref.range_mm > 0)).mean() > 0.995


def test_same_seed_same_scan_other_seed_other_noise():
    a = _sim(noise=True, seed=7).render("rear_down", truck_pose=POSE, t_s=0.5)
    b = _sim(noise=True, seed=7).render("rear_down", truck_pose=POSE, t_s=0.5)
    c = _sim(noise=True, seed=8).render("rear_down", truck_pose=POSE, t_s=0.5)
    for field in ("range_mm", "reflectivity", "labels", "instances", "signal", "column_timestamp_ns"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert not np.array_equal(a.range_mm, c.range_mm)


def test_scan_layout_and_time():
    sim = _sim()
    scan = sim.render("front", t_s=0.3)
    assert scan.shape == (32, 512) and not scan.destaggered
    assert scan.range_mm.dtype == np.uint32 and scan.reflectivity.dtype == np.uint8
    assert scan.labels.dtype == np.uint8 and scan.instances.dtype == np.uint16
    ts = scan.column_timestamp_ns
    assert ts.dtype == np.uint64 and ts[0] == scan.stamp_ns and np.all(np.diff(ts.astype(np.int64)) > 0)
    assert (ts[-1] - ts[0]) < 100_000_000  # one 10 Hz sweep


def test_walking_person_moves_and_swings_its_legs():
    sim = _sim()
    walker = next(a for a in sim.yard.actors if a.path.points[0] == (-16.0, 2.5))
    assert walker.pose_kind == "walk"
    p0, p1 = walker.prims_at(0.0), walker.prims_at(1.0)
    moved = np.linalg.norm(p1[0].pose[:2, 3] - p0[0].pose[:2, 3])  # the torso
    assert moved == pytest.approx(1.4, abs=0.05)  # the pelvis bobs a little with the gait
    thighs0 = [p.pose[:3, :3] for p in p0 if p.kind == "cyl" and 0.065 < p.half[0] < 0.09]
    thighs1 = [p.pose[:3, :3] for p in p1 if p.kind == "cyl" and 0.065 < p.half[0] < 0.09]
    assert len(thighs0) == 2 and not np.allclose(thighs0[0], thighs1[0])
