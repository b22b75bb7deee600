"""services/safety/guard.py on ray-cast Frames (tests/safety/guard_scenes.py) and on real Ouster frames."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from guard_scenes import FRONT_MOUNT, REAR_MOUNT, SETTINGS, Scene, render, render_rear

from services.safety import guard as G
from services.safety.config import GuardMount, GuardSettings

MAX_HEIGHT_M = 2.5
AHEAD = (3.0, 8.0, -1.0, 1.0)  # x0, x1, y0, y1: the stretch in front of the truck the fields cover


def scan(scene: Scene, rear: bool = False, settings: GuardSettings = SETTINGS) -> G.GuardScan:
    xyz, valid = render_rear(scene) if rear else render(scene)
    return G.scan(xyz, valid, REAR_MOUNT if rear else FRONT_MOUNT, settings, MAX_HEIGHT_M)


def inside(xy: np.ndarray, box=AHEAD) -> int:
    x, y = xy[:, 0], xy[:, 1]
    return int(np.count_nonzero((x >= box[0]) & (x <= box[1]) & (y >= box[2]) & (y <= box[3])))


@pytest.mark.parametrize(
    "scene",
    [
        Scene(),
        Scene(pitch_rad=math.radians(3)),  # nose down: the ground rises ahead in the vehicle frame
        Scene(pitch_rad=math.radians(-3)),
        Scene(slope=0.12, ramp_x_m=5.0),  # a 12 % ramp up from 5 m
        Scene(slope=-0.12, ramp_x_m=4.0),  # and down
        Scene(boxes=[(5.0, 5.5, -0.3, 0.3, 0.0, 0.12)]),  # rough ground: below the obstacle height
        Scene(boxes=[(5.0, 5.5, -2.0, 2.0, 3.0, 3.3)]),  # a beam overhead, above max_height_m
    ],
    ids=["flat", "pitch+3deg", "pitch-3deg", "ramp-up", "ramp-down", "rough", "overhead"],
)
def test_clear_ground_has_no_obstacle_and_no_hazard(scene):
    g = scan(scene)
    assert inside(g.obstacle_xy) == 0 and inside(g.hazard_xy) == 0
    assert not g.blind and g.ground_cells > 1000 and g.returns > 10_000


@pytest.mark.parametrize("pitch_deg", [-3.0, 0.0, 3.0])
def test_a_box_on_the_ground_is_an_obstacle_where_it_stands(pitch_deg):
    k = math.tan(math.radians(pitch_deg))
    box = (5.0, 5.4, -0.3, 0.3, k * 5.0, k * 5.0 + 0.4)
    g = scan(Scene(pitch_rad=math.radians(pitch_deg), boxes=[box]))
    assert inside(g.obstacle_xy, (4.9, 5.5, -0.35, 0.35)) > 20
    assert inside(g.obstacle_xy) == inside(g.obstacle_xy, (4.9, 5.5, -0.35, 0.35))  # nothing else


def test_a_person_on_a_ramp_is_an_obstacle():
    g = scan(Scene(slope=0.12, ramp_x_m=4.0, boxes=[(6.0, 6.3, -0.2, 0.2, 0.24, 1.94)]))
    assert inside(g.obstacle_xy, (5.9, 6.4, -0.3, 0.3)) > 20


def test_the_rear_sensor_sees_a_person_behind():
    g = scan(Scene(boxes=[(-4.0, -3.7, -0.2, 0.2, 0.0, 1.7)]), rear=True)
    assert inside(g.obstacle_xy, (-4.1, -3.6, -0.3, 0.3)) > 20 and not g.blind


def test_a_dock_edge_is_a_hazard_beyond_it():
    g = scan(Scene(edge_x_m=6.0))
    assert inside(g.hazard_xy, (6.0, 8.0, -1.0, 1.0)) > 5
    assert inside(g.hazard_xy, (3.0, 5.7, -1.0, 1.0)) == 0 and inside(g.obstacle_xy) == 0


def test_missing_ground_is_a_hazard_and_a_shadow_is_not():
    xyz, valid = render(Scene())
    x, y = xyz[0], xyz[1]
    hole = (x > 5.0) & (x < 6.5) & (np.abs(y) < 0.6)  # a pit, or a black puddle that returns nothing
    g = G.scan(xyz, np.where(hole, 0, valid).astype(np.uint8), FRONT_MOUNT, SETTINGS, MAX_HEIGHT_M)
    assert inside(g.hazard_xy, (4.9, 6.6, -0.7, 0.7)) > 0
    g = scan(Scene(boxes=[(4.0, 4.3, -0.3, 0.3, 0.0, 1.0)]))  # the box's own shadow behind it
    assert inside(g.hazard_xy) == 0 and inside(g.obstacle_xy, (3.9, 4.4, -0.4, 0.4)) > 0


def test_a_blocked_window_is_blind_not_clear():
    xyz, valid = render(Scene())
    az = np.degrees(np.arctan2(xyz[1] - 0.0, xyz[0] - 1.3))
    mud = (az > -20) & (az < 20)  # returns gone over 40 degrees straight ahead
    g = G.scan(xyz, np.where(mud, 0, valid).astype(np.uint8), FRONT_MOUNT, SETTINGS, MAX_HEIGHT_M)
    assert g.blind and len(g.blind_groups) >= 2
    none = G.scan(xyz, np.zeros_like(valid), FRONT_MOUNT, SETTINGS, MAX_HEIGHT_M)
    assert none.blind and len(none.blind_groups) == SETTINGS.blind_groups and none.returns == 0


def test_a_close_wall_is_seen_not_blind():
    g = scan(Scene(boxes=[(3.2, 3.4, -5.0, 5.0, 0.0, 3.0)]))
    assert not g.blind and inside(g.obstacle_xy, (3.1, 3.5, -1.0, 1.0)) > 50


def test_self_mask_drops_the_truck_and_only_it():
    xyz, valid = render(Scene())
    load = (3.0, 3.6, -0.45, 0.45, 0.1, 1.2)  # a pallet load on the forks, in the mask of this mount
    grown = (2.95, 3.65, -0.5, 0.5, 0.05, 1.25)
    masked = GuardMount(**{**FRONT_MOUNT.model_dump(), "self_mask": [*FRONT_MOUNT.self_mask, grown]})
    scene = Scene(boxes=[load])
    xyz, valid = render(scene)
    assert inside(G.scan(xyz, valid, FRONT_MOUNT, SETTINGS, MAX_HEIGHT_M).obstacle_xy) > 0
    assert inside(G.scan(xyz, valid, masked, SETTINGS, MAX_HEIGHT_M).obstacle_xy) == 0


def test_nan_points_and_the_valid_mask_are_respected():
    xyz, valid = render(Scene(boxes=[(5.0, 5.4, -0.3, 0.3, 0.0, 0.4)]))
    bad = xyz.copy()
    bad[:, (xyz[0] > 4.9) & (xyz[0] < 5.5)] = np.nan
    g = G.scan(bad, valid, FRONT_MOUNT, SETTINGS, MAX_HEIGHT_M)
    assert inside(g.obstacle_xy, (4.9, 5.5, -0.35, 0.35)) == 0 and np.isfinite(g.obstacle_xy).all()


def test_shape_mismatch_raises():
    with pytest.raises(ValueError, match="does not match"):
        G.scan(np.zeros((3, 4, 8), np.float32), np.zeros((4, 9), np.uint8), FRONT_MOUNT, SETTINGS, 2.5)


def test_kernels_compiled_equal_python():
    """The numba kernels against their own Python (py_func): the same cells, ground and flags."""
    xyz, valid = render(Scene(slope=0.1, ramp_x_m=4.0, boxes=[(5.0, 6.0, -1.0, 1.0, 0.0, 1.0)]), columns=64)
    valid[0, 0] = 1  # a pixel marked valid with a NaN point
    xyz[:, 0, 0] = np.nan
    n_sec, n_bins, bin_m = 64, 40, 0.25
    masks = np.array(FRONT_MOUNT.self_mask, np.float64)
    out = []
    for fn in (G._bin, G._bin.py_func):
        cell, minz, count = (
            np.empty(xyz[0].size, np.int64),
            np.full(n_sec * n_bins, np.inf),
            np.zeros(n_sec * n_bins, np.int32),
        )
        used = fn(xyz, valid, 1.3, 0.0, masks, n_sec, bin_m, n_bins, cell, minz, count)
        out.append((used, cell, minz, count))
    assert out[0][0] == out[1][0] and all(
        np.array_equal(a, b) for a, b in zip(out[0][1:], out[1][1:], strict=True)
    )
    _, cell, minz, count = out[0]
    grounds = []
    for fn in (G._ground, G._ground.py_func):
        ground, state = np.zeros(n_sec * n_bins), np.zeros(n_sec * n_bins, np.uint8)
        grounds.append((fn(minz, count, n_sec, n_bins, bin_m, 0.08, 0.2, 0.15, ground, state), ground, state))
    assert grounds[0][0] == grounds[1][0]
    assert np.array_equal(grounds[0][1], grounds[1][1]) and np.array_equal(grounds[0][2], grounds[1][2])
    assert {G.GROUND, G.EMPTY, G.RAISED} <= set(np.unique(grounds[0][2]).tolist())
    flags = [np.empty(xyz[0].size, np.uint8) for _ in range(2)]
    n = [
        fn(xyz, cell, grounds[0][1], 0.2, 2.5, f)
        for fn, f in zip((G._obstacles, G._obstacles.py_func), flags, strict=True)
    ]
    assert n[0] == n[1] > 0 and np.array_equal(flags[0], flags[1])
    drop = grounds[0][1].copy()
    state = np.zeros_like(grounds[0][2])
    minz2 = minz.copy()
    minz2[5] = -2.0  # a return far below the ground: a drop cell
    count2 = count.copy()
    count2[5] = max(count2[5], 1)
    G._ground.py_func(minz2, count2, n_sec, n_bins, bin_m, 0.08, 0.2, 0.15, drop, state)
    assert state[5] == G.DROP


# ---- real frames ----------------------------------------------------------------------------------
OSF = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "ouster" / "pose_delta_1_128.osf"


def _levelled(index: int) -> tuple[np.ndarray, np.ndarray]:
    """The recording's frame in a levelled frame: the largest plane (RANSAC) is z = 0, sensor above it."""
    from forksense.lidar import ouster_io

    with ouster_io.open_recording(OSF) as rec:
        for i, s in rec:
            if i == index:
                info = rec.sensor_info[i]
                xyz = ouster_io.destagger(info, ouster_io.xyz_from_range(info, s.range_mm))
                valid = ouster_io.destagger(info, s.range_mm) > 0
                break
    p = xyz[valid]
    rng = np.random.default_rng(0)
    best = (0, None, 0.0)
    for _ in range(200):
        a, b, c = p[rng.choice(len(p), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-6:
            continue
        n = n / np.linalg.norm(n)
        d = -float(n @ a)
        hits = int(np.count_nonzero(np.abs(p @ n + d) < 0.1))
        if hits > best[0]:
            best = (hits, n, d)
    _, n, d = best
    n, d = (n, d) if d > 0 else (-n, -d)
    v, c = np.cross(n, [0, 0, 1.0]), float(n[2])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    rot = np.eye(3) + vx + vx @ vx / (1 + c)
    q = xyz.reshape(-1, 3) @ rot.T
    q[:, 2] += d
    return np.ascontiguousarray(q.reshape(xyz.shape).transpose(2, 0, 1).astype(np.float32)), valid.astype(
        np.uint8
    )


@pytest.mark.skipif(not OSF.exists(), reason=f"real Ouster recording not found at {OSF}")
def test_real_frame_trees_are_obstacles_and_the_road_is_ground():
    """The OS-1 of the recording, pitched ~16 deg, sees a road ahead and trees on its right (-y): the
    network labels those trees car/object; the guard needs no label to count them."""
    xyz, valid = _levelled(1)
    mount = GuardMount(origin_xy_m=(0.0, 0.0), ground_range_m=(5.0, 12.0), ground_azimuth_deg=(-30.0, 30.0))
    g = G.scan(xyz, valid, mount, GuardSettings(), MAX_HEIGHT_M)
    road = (6.0, 14.0, -3.0, 3.0)
    assert inside(g.obstacle_xy, road) <= 5 and inside(g.hazard_xy, road) == 0
    assert inside(g.obstacle_xy, (0.0, 15.0, -15.0, -8.0)) > 500  # the trees
    assert not g.blind


def test_a_band_shorter_than_a_missing_run_and_warm_up():
    mount = GuardMount(origin_xy_m=(1.3, 0.0), ground_range_m=(3.0, 3.5), ground_azimuth_deg=(-70.0, 70.0))
    xyz, valid = render(Scene())
    g = G.scan(xyz, np.zeros_like(valid), mount, SETTINGS, MAX_HEIGHT_M)
    assert len(g.hazard_xy) == 0 and g.blind  # no run of 1 m fits a 0.5 m band; blind says it
    G.warm_up()


def test_a_lone_return_in_the_air_is_no_obstacle_but_a_pair_of_neighbours_is():
    """Dust and raindrops give isolated returns: drop_isolated keeps only flagged pixels with a flagged
    neighbour within SPECK_GAP_M (the neighbour across the azimuth seam counts; none across a row edge)."""
    import numpy as np

    from services.safety.guard import SPECK_GAP_M, drop_isolated

    h, w = 4, 8
    xyz = np.zeros((3, h, w), np.float32)
    xyz[0] = np.arange(w, dtype=np.float32)  # neighbouring columns 1 m apart: never close by themselves
    flags = np.zeros(h * w, np.uint8)
    flags[1 * w + 2] = 1  # a lone speck
    flags[2 * w + 5] = flags[3 * w + 5] = 1  # two rows of one column, the same point: an obstacle
    xyz[:, 3, 5] = xyz[:, 2, 5]
    flags[0 * w + 0] = flags[0 * w + w - 1] = 1  # across the azimuth seam, made close
    xyz[:, 0, w - 1] = xyz[:, 0, 0] + np.float32(SPECK_GAP_M / 2)
    flags[3 * w + 1] = 1  # flagged in the bottom row, its only candidate above is too far
    out = drop_isolated(flags, xyz.reshape(3, -1).reshape(3, h, w), h, w)
    assert set(np.flatnonzero(out)) == {2 * w + 5, 3 * w + 5, 0, w - 1}
