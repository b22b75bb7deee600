"""SemanticKITTI-layout writer and reader: exact round trip, validation errors, label mapping."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from forksense.contracts import classes
from forksense.lidar import kitti

H, W = 8, 16
META = json.dumps({"lidar_data_format": {"pixels_per_column": H, "columns_per_frame": W}, "x": 1})


def _image(seed: int):
    rng = np.random.default_rng(seed)
    xyz = rng.normal(0, 10, (H, W, 3)).astype(np.float32)
    xyz[rng.random((H, W)) < 0.3] = 0.0  # no return
    refl = rng.integers(0, 256, (H, W), dtype=np.uint8)
    labels = rng.integers(0, classes.NUM_CLASSES, (H, W), dtype=np.uint8)
    inst = rng.integers(0, 1 << 16, (H, W), dtype=np.uint16)
    return xyz, refl, labels, inst


def _write(root, n=3, seq=0, **kw):
    ext = np.eye(4)
    ext[:3, 3] = [1.0, 0.0, 2.5]
    kitti.write_sequence_meta(root, seq, "front", META, ext, run=7, split="train", **kw)
    images = [_image(i) for i in range(n)]
    for i, (xyz, refl, labels, inst) in enumerate(images):
        kitti.write_scan(root, seq, i, xyz, refl, labels, inst)
    return images, ext


def test_round_trip_exact(tmp_path):
    images, ext = _write(tmp_path)
    kitti.write_dataset_yaml(tmp_path, {"train": [0], "valid": [], "test": []})
    ds = kitti.KittiDataset(tmp_path, split="train")
    assert len(ds) == 3
    for i, (xyz, refl, labels, inst) in enumerate(images):
        f = ds.read(i)
        assert f.ordered and f.sensor == "front" and (f.sequence, f.index) == (0, i)
        np.testing.assert_array_equal(f.xyz_m, xyz)
        np.testing.assert_array_equal(f.reflectivity, refl)
        np.testing.assert_array_equal(f.labels, labels)
        np.testing.assert_array_equal(f.instances, inst)
        np.testing.assert_array_equal(f.pixel_index, np.arange(H * W))
        np.testing.assert_array_equal(f.point_labels, labels.reshape(-1))
        np.testing.assert_array_equal(f.extrinsics, ext)
    meta = ds.sequence_meta(0)
    assert (meta["height"], meta["width"], meta["run"], meta["split"]) == (H, W, 7, "train")
    assert meta["ouster_metadata"]["x"] == 1


def test_files_are_plain_semantickitti(tmp_path):
    (xyz, refl, labels, inst), _ = (lambda r: (r[0][0], r[1]))(_write(tmp_path, n=1))
    pts = np.fromfile(tmp_path / "sequences/00/velodyne/000000.bin", np.float32).reshape(-1, 4)
    np.testing.assert_array_equal(pts[:, :3], xyz.reshape(-1, 3))
    np.testing.assert_allclose(pts[:, 3], refl.reshape(-1) / 255.0, rtol=1e-6)
    words = np.fromfile(tmp_path / "sequences/00/labels/000000.label", np.uint32)
    np.testing.assert_array_equal(words & 0xFFFF, labels.reshape(-1))
    np.testing.assert_array_equal(words >> 16, inst.reshape(-1))


def test_to_raw_scan(tmp_path):
    images, _ = _write(tmp_path, n=1)
    scan = kitti.to_raw_scan(kitti.KittiDataset(tmp_path).read(0))
    assert scan.destaggered and scan.range_mm is None and scan.shape == (H, W)
    np.testing.assert_array_equal(scan.xyz_m, images[0][0])
    assert scan.column_timestamp_ns.shape == (W,)


def test_forksense_label_map_matches_class_table():
    lmap = kitti.load_label_map("forksense")
    assert lmap.labels == {c.id: c.name for c in classes.CLASSES}
    assert lmap.learning_map == {c.id: c.id for c in classes.CLASSES}
    assert lmap.color_map == {c.id: tuple(reversed(c.color)) for c in classes.CLASSES}
    assert [k for k, v in lmap.learning_ignore.items() if v] == [classes.IGNORE_ID]


# Expected mapping written from the SemanticKITTI class definitions, independently of the YAML.
SEMANTICKITTI_EXPECTED = {
    0: "unlabeled", 1: "unlabeled", 10: "car", 252: "car", 18: "car", 258: "car", 13: "car", 20: "car",
    15: "car", 11: "object", 99: "object", 30: "person", 254: "person", 31: "person", 253: "person",
    32: "person", 255: "person", 40: "driveable_ground", 44: "driveable_ground", 48: "other_ground",
    49: "other_ground", 60: "lane_marking", 70: "vegetation", 71: "vegetation", 72: "vegetation",
    50: "building", 51: "building", 52: "building", 80: "building", 81: "building",
}  # fmt: skip


def test_semantickitti_map():
    lmap = kitti.load_label_map("semantickitti")
    for raw, name in SEMANTICKITTI_EXPECTED.items():
        assert lmap.learning_map[raw] == classes.class_id(name), lmap.labels[raw]
    assert set(lmap.learning_map) == set(lmap.labels) == set(lmap.color_map)
    assert set(lmap.learning_map.values()) <= {c.id for c in classes.CLASSES}
    for ours, raw in lmap.learning_map_inv.items():
        assert ours == 2 or lmap.learning_map[raw] == ours  # no forklift in SemanticKITTI
    assert lmap.split["valid"] == [8]


def _velodyne(root, seq, pts, raw_labels):
    d = kitti.sequence_dir(root, seq)
    (d / "velodyne").mkdir(parents=True)
    (d / "labels").mkdir()
    np.asarray(pts, np.float32).tofile(d / "velodyne/000000.bin")
    np.asarray(raw_labels, np.uint32).tofile(d / "labels/000000.label")


def test_unordered_cloud_projection_keeps_every_point(tmp_path):
    # Two points on the same ray: the nearer one owns the pixel, both keep their pixel index.
    pts = [[10, 0, 0, 0.5], [5, 0, 0, 0.2], [0, 10, -1, 1.0], [-3, -3, 0.1, 0.0]]
    raw = [10 | (3 << 16), 30, 40, 258]
    _velodyne(tmp_path, 8, pts, raw)
    proj = kitti.SphericalProjection(height=16, width=64)
    f = kitti.KittiDataset(tmp_path, split="valid", projection=proj).read(0)
    assert not f.ordered and f.sensor == "velodyne" and f.xyz_m.shape == (16, 64, 3)
    assert f.pixel_index.shape == (4,) and f.pixel_index[0] == f.pixel_index[1]
    np.testing.assert_array_equal(f.point_labels, [1, 3, 5, 1])
    flat = f.labels.reshape(-1)
    assert flat[f.pixel_index[0]] == 3  # the nearer point (person at 5 m)
    assert f.reflectivity.reshape(-1)[f.pixel_index[2]] == 255
    # Paper formula: x-axis -> u = W/2; +y (left) -> u = W/4.
    assert f.pixel_index[0] % 64 == 32 and f.pixel_index[2] % 64 == 16
    v, u = proj.pixels(np.array([[10.0, 0, 10 * np.tan(np.radians(3.0)) - 1e-6]]))
    assert v[0] == 0


@pytest.mark.parametrize(
    "breakage, message",
    [
        ("missing_label", "label file missing"),
        ("bad_bin_size", "not a multiple of 16"),
        ("wrong_point_count", "says a 8x16 image"),
        ("unknown_id", "not in label map"),
        ("short_label", "one uint32 per point"),
    ],
)
def test_validation_errors_name_the_file(tmp_path, breakage, message):
    _write(tmp_path, n=2)
    seq = tmp_path / "sequences/00"
    target = {
        "missing_label": seq / "labels/000001.label",
        "bad_bin_size": seq / "velodyne/000001.bin",
        "wrong_point_count": seq / "velodyne/000001.bin",
        "unknown_id": seq / "labels/000001.label",
        "short_label": seq / "labels/000001.label",
    }[breakage]
    if breakage == "missing_label":
        target.unlink()
    elif breakage == "bad_bin_size":
        target.write_bytes(target.read_bytes()[:-4])
    elif breakage == "wrong_point_count":
        target.write_bytes(target.read_bytes()[:-16])
    elif breakage == "unknown_id":
        np.full(H * W, 77, np.uint32).tofile(target)
    else:
        target.write_bytes(target.read_bytes()[:-4])
    with pytest.raises(kitti.KittiFormatError) as err:
        kitti.KittiDataset(tmp_path, label_map="forksense")
    text = str(err.value)
    assert message in text and str(target) in text and "\n" not in text


def test_test_split_needs_no_labels(tmp_path):
    _write(tmp_path, n=1, seq=3)
    (tmp_path / "sequences/03/labels/000000.label").unlink()
    kitti.write_dataset_yaml(tmp_path, {"train": [], "valid": [], "test": [3]})
    f = kitti.KittiDataset(tmp_path, split="test").read(0)
    assert f.labels is None and f.point_labels is None
    with pytest.raises(kitti.KittiFormatError, match="label file missing"):
        kitti.KittiDataset(tmp_path)


def test_dataset_yaml_is_a_full_label_map(tmp_path):
    path = kitti.write_dataset_yaml(tmp_path, {"train": [0, 1], "valid": [2], "test": []})
    doc = yaml.safe_load(path.read_text())
    assert {"labels", "color_map", "learning_map", "learning_map_inv", "learning_ignore", "split"} <= set(doc)
    assert doc["split"] == {"train": [0, 1], "valid": [2], "test": []}
    (tmp_path / "sequences/00").mkdir(parents=True)
    with pytest.raises(kitti.KittiFormatError, match="sequence of split 'train' missing"):
        kitti.KittiDataset(tmp_path, split="train")
