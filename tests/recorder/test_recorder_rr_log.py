"""Pure recorder pieces: logging functions (read back with rerun's own reader), fields, images, decimation."""

from __future__ import annotations

import numpy as np
import pytest
import rerun as rr

from forksense.contracts.classes import CLASSES
from forksense.lidar.geometry import destagger
from services.recorder import rr_log, snapshot
from services.recorder.decimate import Decimator

T0 = 1_765_000_000_000_000_000


def record(path, fn) -> dict:
    rec = rr.RecordingStream("forksense_test", recording_id="t")
    rec.save(str(path))
    fn(rec)
    rec.flush()
    rec.disconnect()
    return snapshot.read(path)


def test_short_sequence_reads_back_with_entities_counts_and_capture_times(tmp_path):
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(1000, 3)).astype(np.float32)
    ids = rng.integers(0, 10, 1000).astype(np.uint8)
    labels = rng.integers(0, 10, (16, 64)).astype(np.uint8)

    def log(rec):
        rr_log.log_static(rec, {"front": np.eye(4), "rear_down": np.eye(4)})
        for i in range(3):
            rr_log.set_time(rec, T0 + i * 100_000_000, 10 + i)
            rr_log.log_points(rec, "front", xyz, ids, every_nth=3)
            rr_log.log_label_image(rec, "front", labels)
            rr_log.log_range(rec, "front", labels.astype(np.uint32) * 1000 + 1)
            rr_log.log_vehicle(rec, 1.0 + i, 0.0)

    ent = record(tmp_path / "a.rrd", log)
    points = ent["/vehicle/points/front"]
    assert [r.capture_ns for r in points] == [T0, T0 + 100_000_000, T0 + 200_000_000]
    assert [r.seq for r in points] == [10, 11, 12]
    scans = snapshot.points(ent, "front")
    assert [t for t, _, _ in scans] == [T0, T0 + 100_000_000, T0 + 200_000_000]
    assert len(scans[0][1]) == 334  # ceil(1000 / 3): the points and the ground together
    ground = rr_log.GROUND_IDS[ids[::3]]
    order = np.concatenate([np.flatnonzero(~ground), np.flatnonzero(ground)])  # the rest, then the ground
    np.testing.assert_array_equal(scans[1][2], ids[::3][order])
    np.testing.assert_allclose(scans[2][1], xyz[::3][order])
    np.testing.assert_array_equal(snapshot.image(ent["/images/front/labels"][0], "SegmentationImage"), labels)
    assert [float(r.values["Scalars:scalars"][0]) for r in ent["/plots/speed/speed_mps"]] == [1.0, 2.0, 3.0]
    np.testing.assert_allclose(snapshot.depth_m(ent["/images/front/range"][0]), labels + 0.001, rtol=1e-6)
    assert {"/vehicle/sensors/front", "/vehicle/sensors/rear_down", "/"} <= ent.keys()


def test_annotation_context_is_the_class_table_logged_static(tmp_path):
    ent = record(tmp_path / "a.rrd", lambda rec: rr_log.log_static(rec, {}))
    (row,) = ent["/"]
    assert row.capture_ns is None  # static: on no timeline
    got = {
        e["class_id"]: (e["class_description"]["info"]["label"], e["class_description"]["info"]["color"])
        for e in row.values["AnnotationContext:context"][0]
    }
    for c in CLASSES:
        r, g, b = c.color
        assert got[c.id] == (c.name, (r << 24) | (g << 16) | (b << 8) | 0xFF)


def test_extrinsics_rejects_a_non_4x4_pose():
    rec = rr.RecordingStream("t")
    with pytest.raises(ValueError, match="4 x 4"):
        rr_log.log_extrinsics(rec, "front", np.eye(3))


def test_straight_field_is_a_closed_box_ahead_of_the_truck():
    poly = rr_log.field_polygon(3.0, 1.6, 0.0, start_x_m=2.3, wheelbase_m=1.6)
    np.testing.assert_allclose(poly[0], poly[-1])
    assert poly[:, 0].min() == pytest.approx(2.3) and poly[:, 0].max() == pytest.approx(5.3)
    assert poly[:, 1].min() == pytest.approx(-0.8) and poly[:, 1].max() == pytest.approx(0.8)
    assert np.all(poly[:, 2] == 0)


@pytest.mark.parametrize("steer, side", [(0.3, 1), (-0.3, -1)])
def test_steered_field_bends_to_the_turning_side(steer, side):
    poly = rr_log.field_polygon(4.0, 1.6, steer, start_x_m=2.3, wheelbase_m=1.6)
    far_end = poly[len(poly) // 2 - 1 : len(poly) // 2 + 1]  # last left and last right sample
    assert side * far_end[:, 1].mean() > 0.5


def test_reverse_field_lies_behind_and_zero_length_is_empty():
    poly = rr_log.field_polygon(2.0, 1.6, 0.0, start_x_m=-0.6, wheelbase_m=1.6, reverse=True)
    assert poly[:, 0].max() == pytest.approx(-0.6) and poly[:, 0].min() == pytest.approx(-2.6)
    assert rr_log.field_polygon(0.0, 1.6, 0.0, 2.3, 1.6).shape == (0, 3)


def test_fields_read_back_as_line_strips(tmp_path):
    stop = rr_log.field_polygon(2.0, 1.6, 0.0, 2.3, 1.6)

    def log(rec):
        rr_log.set_time(rec, T0, 1)
        rr_log.log_fields(rec, {"stop": stop, "slow": np.zeros((0, 3))}, active="stop")

    ent = record(tmp_path / "f.rrd", log)
    np.testing.assert_allclose(
        ent["/vehicle/fields/stop"][0].values["LineStrips3D:strips"][0][:, :2], stop[:, :2]
    )
    assert ent["/vehicle/fields/slow"][0].values["LineStrips3D:strips"] == []


def test_destagger_rolls_each_row_by_its_shift():
    img = np.arange(4 * 8).reshape(4, 8)
    shifts = np.array([0, 1, 3, -2])
    out = destagger(img, shifts)
    for r in range(4):
        np.testing.assert_array_equal(out[r], np.roll(img[r], shifts[r]))
    with pytest.raises(ValueError, match="pixel shifts"):
        destagger(img, shifts[:3])


def test_normals_map_to_the_usual_colours():
    n = np.zeros((3, 1, 2), dtype=np.float32)
    n[:, 0, 0] = [0, 0, 1]
    n[:, 0, 1] = [-1, 0, 0]
    rgb = rr_log.normals_to_rgb(n)
    assert rgb.shape == (1, 2, 3)
    assert rgb[0, 0].tolist() == [127, 127, 255] and rgb[0, 1].tolist() == [0, 127, 127]


def test_unnormalize_inverts_the_packing_and_checks_counts():
    raw = np.random.default_rng(1).normal(size=(2, 3, 4)).astype(np.float32)
    mean, std = [1.0, -2.0], [0.5, 4.0]
    packed = (raw - np.array(mean)[:, None, None]) / np.array(std)[:, None, None]
    out = rr_log.unnormalize_channels(packed, ["range", "nx"], mean, std)
    np.testing.assert_allclose(out["nx"], raw[1], rtol=1e-5)
    with pytest.raises(ValueError, match="channels"):
        rr_log.unnormalize_channels(packed, ["range"], mean[:1], std[:1])


@pytest.mark.parametrize(
    "stages, expected",
    [
        ([], {}),
        ([("inference", T0 + 2_000_000, T0 + 10_000_000)], {"inference": 8.0, "end_to_end": 10.0}),
        (
            [("preprocess", T0, T0 + 3_000_000), ("safety", T0 + 20_000_000, T0 + 21_000_000)],
            {"preprocess": 3.0, "safety": 1.0, "end_to_end": 21.0},
        ),
    ],
)
def test_stage_latencies(stages, expected):
    assert rr_log.stage_latencies_ms(T0, stages) == pytest.approx(expected)


def test_decimator_takes_every_nth_per_stream_and_sensor():
    d = Decimator({"scan": 3})
    taken = [d.take("scan", "front") for _ in range(7)]
    assert taken == [True, False, False, True, False, False, True]
    assert d.take("scan", "rear_down") is True  # its own count
    assert all(d.take("health") for _ in range(4))  # default 1
    assert d.skipped["scan"] == 4
    with pytest.raises(ValueError):
        Decimator({"scan": 0})


def test_points_and_labels_must_agree():
    with pytest.raises(ValueError, match="N x 3"):
        rr_log.decimate_points(np.zeros((5, 3)), np.zeros(4), 1)


def test_ground_is_drawn_apart_small_and_the_rest_sized_by_range(tmp_path):
    person, ground = 3, 5  # class ids (forksense/contracts/classes.py)
    xyz = np.array([[2.0, 0.0, 1.0], [20.0, 0.0, 1.0], [5.0, 1.0, 0.0]], dtype=np.float32)
    ids = np.array([person, person, ground], dtype=np.uint8)
    ent = record(tmp_path / "p.rrd", lambda rec: rr_log.log_points(rec, "front", xyz, ids))
    above, low = ent["/vehicle/points/front"][0].values, ent["/vehicle/ground/front"][0].values
    np.testing.assert_array_equal(above["Points3D:class_ids"], [person, person])
    np.testing.assert_array_equal(low["Points3D:class_ids"], [ground])
    near, far = above["Points3D:radii"]
    assert far > 3 * near and low["Points3D:radii"][0] <= near


def test_fields_are_lifted_to_one_height_each_above_the_ground(tmp_path):
    poly = rr_log.field_polygon(4.0, 1.2, 0.0, 2.3, 1.6)

    def log(rec):
        rr_log.log_fields(rec, {"stop": poly, "slow": poly}, active="slow")

    ent = record(tmp_path / "f.rrd", log)
    stop = ent["/vehicle/fields/stop"][0].values
    slow = ent["/vehicle/fields/slow"][0].values
    z_stop = set(stop["LineStrips3D:strips"][0][:, 2])
    z_slow = set(slow["LineStrips3D:strips"][0][:, 2])
    assert len(z_stop) == len(z_slow) == 1 and min(z_slow) > 0 and z_stop != z_slow
    np.testing.assert_allclose(stop["LineStrips3D:strips"][0][:, :2], poly[:, :2])  # only lifted
    assert slow["LineStrips3D:radii"][0] > stop["LineStrips3D:radii"][0]  # the active one thicker


def test_markers_sit_on_the_path_at_their_distance_and_clear_when_none(tmp_path):
    ahead = rr_log.path_point(3.0, 0.0, 2.3, 1.6)
    np.testing.assert_allclose(ahead, [5.3, 0.0, rr_log.MARKER_HEIGHT_M])
    behind = rr_log.path_point(2.0, 0.0, -0.6, 1.6, reverse=True)
    np.testing.assert_allclose(behind[:2], [-2.6, 0.0])
    left = rr_log.path_point(3.0, 0.3, 2.3, 1.6)
    assert left[1] > 0 and np.hypot(left[0] - 2.3, left[1]) < 3.0  # an arc to the left: shorter chord

    def log(rec):
        rr_log.set_time(rec, T0, 1)
        rr_log.log_markers(rec, {"person": ahead, "obstacle": None}, {"person": 3.04, "obstacle": -1.0})

    ent = record(tmp_path / "m.rrd", log)
    assert ent["/vehicle/markers/person"][0].values["Points3D:labels"] == ["person 3.0 m"]
    assert "/vehicle/markers/obstacle" in ent  # a Clear, logged


def test_field_and_marker_colours_are_apart_from_every_class_colour():
    """A field or a marker must never read as points of a class (a person is red, a forklift orange)."""
    from forksense.contracts.classes import CLASSES

    for color in (*rr_log.FIELD_COLORS.values(), *rr_log.MARKER_COLORS.values()):
        for c in CLASSES[1:]:
            assert max(abs(a - b) for a, b in zip(color, c.color, strict=True)) > 45, (color, c.name)
