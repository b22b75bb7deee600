"""`forksense sim generate` / `sim picture`: SemanticKITTI layout that the project's reader takes,
disjoint train/test yards, sequence ids 2r + k, and the same seed giving the same bytes."""

from __future__ import annotations

import filecmp
import json

import numpy as np
import pytest
from ouster.sdk import core

from forksense.lidar.kitti import KittiDataset
from services.cli import main
from services.ingest.sim.dataset import plan_runs

SMALL = ["--resolution", "32x512", "--no-progress"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "ds"
    assert (
        main(
            ["sim", "generate", "--out", str(out), "--sequences", "3", "--frames", "2", "--seed", "5", *SMALL]
        )
        == 0
    )
    return out


def _same_tree(a, b) -> bool:
    cmp = filecmp.dircmp(a, b)
    if cmp.left_only or cmp.right_only or cmp.funny_files:
        return False
    _, mismatch, errors = filecmp.cmpfiles(a, b, cmp.common_files, shallow=False)
    return not mismatch and not errors and all(_same_tree(a / d, b / d) for d in cmp.common_dirs)


def test_layout_is_readable_by_the_kitti_reader(dataset):
    train = KittiDataset(dataset, split="train")
    test = KittiDataset(dataset, split="test")
    assert train.sequences == [0, 1, 2, 3] and test.sequences == [4, 5]  # run r, sensor k -> 2r + k
    assert len(train) == 8 and len(test) == 4
    frame = train.read(1)
    assert frame.xyz_m.shape == (32, 512, 3) and frame.labels.shape == (32, 512)
    valid = np.linalg.norm(frame.xyz_m, axis=2) > 0
    assert 0.15 < valid.mean() < 0.8
    assert not frame.labels[~valid].any()
    # every return has a class but dust / rain specks and mixed pixels at depth edges (0, ignored)
    assert (frame.labels[valid] == 0).mean() < 0.03


def test_sequence_meta_records_run_sensor_split_and_extrinsics(dataset):
    for seq, (run, sensor, split) in {0: (0, "front", "train"), 3: (1, "rear_down", "train"),
                                      5: (2, "rear_down", "test")}.items():  # fmt: skip
        meta = json.loads((dataset / "sequences" / f"{seq:02d}" / "forksense.json").read_text())
        assert (meta["run"], meta["sensor"], meta["split"]) == (run, sensor, split)
        ext = np.asarray(meta["extrinsics"])
        assert ext.shape == (4, 4) and ext[2, 3] == pytest.approx(2.3)
        info = core.SensorInfo(json.dumps(meta["ouster_metadata"]))
        assert (info.h, info.w) == (32, 512)
        times = (dataset / "sequences" / f"{seq:02d}" / "times.txt").read_text().split()
        t0, t1 = (float(t) for t in times)  # a random start along the route, then the frame period
        assert t0 >= 0.0 and t1 - t0 == pytest.approx(0.5)


def test_points_are_in_the_sensor_frame(dataset):
    """Ground points moved by the extrinsics and the recorded pose lie on z = 0 of the yard."""
    seq = dataset / "sequences" / "01"
    frame = KittiDataset(dataset, split="train").read(2)  # sequence 01 (rear_down), frame 0
    assert frame.sequence == 1 and frame.index == 0
    pose = np.vstack([np.loadtxt(seq / "poses.txt")[0].reshape(3, 4), [0, 0, 0, 1]])
    pts = frame.xyz_m.reshape(-1, 3).astype(np.float64)
    ground = frame.labels.reshape(-1) == 5
    z = (pts[ground] @ pose[:3, :3].T + pose[:3, 3])[:, 2]
    assert ground.sum() > 50 and np.median(np.abs(z)) < 0.03


def test_train_and_test_yards_differ():
    plans = plan_runs(10, seed=3)
    assert [p.split for p in plans] == ["train"] * 8 + ["test"] * 2
    train = {p.layout_seed for p in plans if p.split == "train"}
    assert len(train) == 8 and not train & {p.layout_seed for p in plans if p.split == "test"}


def test_same_seed_same_bytes_other_seed_other_data(dataset, tmp_path):
    again, other = tmp_path / "again", tmp_path / "other"
    assert (
        main(
            [
                "sim",
                "generate",
                "--out",
                str(again),
                "--sequences",
                "3",
                "--frames",
                "2",
                "--seed",
                "5",
                *SMALL,
            ]
        )
        == 0
    )
    assert _same_tree(dataset, again)
    assert main(["sim", "generate", "--out", str(other), "--sequences", "1", "--frames", "1", "--seed", "6",
                 "--sensors", "front", *SMALL]) == 0  # fmt: skip
    a = (dataset / "sequences" / "00" / "velodyne" / "000000.bin").read_bytes()
    b = (other / "sequences" / "00" / "velodyne" / "000000.bin").read_bytes()
    assert a != b and not (other / "sequences" / "01").exists()


def test_bad_arguments_give_exit_code_2(tmp_path, capsys):
    assert main(["sim", "generate", "--out", str(tmp_path), "--frames", "0", *SMALL]) == 2
    assert main(["sim", "generate", "--out", str(tmp_path), "--sensors", "roof", *SMALL]) == 2
    assert "roof" in capsys.readouterr().err
    assert (
        main(["sim", "picture", "--out", str(tmp_path / "p.png"), "--scenario", str(tmp_path / "no.yaml")])
        == 2
    )


def test_osf_output_keeps_labels(tmp_path):
    from forksense.lidar.ouster_io import open_recording

    out = tmp_path / "ds"
    assert (
        main(["sim", "generate", "--out", str(out), "--sequences", "1", "--frames", "2", "--osf", *SMALL])
        == 0
    )
    osf = out / "osf" / "run_00.osf"
    with open_recording(osf) as rec:
        scans = list(rec)
    assert len(scans) == 4
    _, scan = scans[0]
    assert scan.labels is not None and scan.labels.any() and scan.shape == (32, 512)


def test_picture_is_written(tmp_path):
    import cv2

    png = tmp_path / "pic.png"
    assert main(["sim", "picture", "--out", str(png), "--resolution", "32x512", "--t", "1"]) == 0
    img = cv2.imread(str(png))
    assert img.shape[1] == 512 and img.shape[0] > 6 * 64  # 2 sensors x 3 panels of 32 rows x 2
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20
