"""`forksense segment`: every complete frame of every sensor of synthetic and real recordings segmented."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from forksense.lidar import ouster_io
from forksense.lidar.geometry import mount_transform
from forksense.lidar.preprocessing import NPZ_ARRAYS
from forksense.paths import SHIPPED_MODELS_DIR
from services.cli import main

# the one shipped model (the inference service refuses a folder with several), or None
SHIPPED = next(iter(sorted(SHIPPED_MODELS_DIR.glob("*.onnx"))), None)


@pytest.fixture(scope="module", autouse=True)
def _shipped():
    if SHIPPED is None:
        pytest.skip("no shipped model")


def _mounts(tmp_path: Path, names) -> Path:
    path = tmp_path / "mounts.yaml"
    doc = {"mounts": {n: {"xyz_m": [1.2, 0.0, 1.9], "rpy_deg": [0.0, 8.0, 0.0]} for n in names}}
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize("kind, columns", [("osf", 1024), ("pcap", 2048), ("osf", 2048), ("pcap", 1024)])
def test_every_complete_frame_is_written(tmp_path, synthetic_ouster, capsys, kind, columns):
    rec = synthetic_ouster.write_ground_recording(
        tmp_path / f"r.{kind}", columns, 3, mount_transform((1.2, 0, 1.9), (0, 8, 0))
    )
    out = tmp_path / "seg"
    args = [
        "segment",
        str(rec),
        "--out",
        str(out),
        "--sensor",
        "front",
        "--mounts",
        str(_mounts(tmp_path, ["front"])),
    ]
    assert main(args) == 0, capsys.readouterr().err
    files = sorted(out.glob("front_*.npz"))
    assert [f.name for f in files] == ["front_000000.npz", "front_000001.npz", "front_000002.npz"]
    d = np.load(files[0])
    assert set(d.files) == {*NPZ_ARRAYS, "labels", "confidence"}
    assert d["labels"].shape == (128, columns) and d["labels"].dtype == np.uint8
    assert d["confidence"].dtype == np.float32 and d["confidence"].shape == (128, columns)
    assert np.all(d["labels"][~d["valid"]] == 0) and np.all(d["labels"][d["valid"]] > 0)
    assert abs(float(np.median(d["z"][d["valid"]]))) < 0.3  # the mount levels the synthetic ground
    summary = json.loads((out / "segment.json").read_text())
    assert summary["frames"] == {"front": 3} and summary["sensors"]["front"]["mode"] == f"128x{columns}@10"
    assert summary["model"].endswith(SHIPPED.name)  # no --model: the shipped one


def test_rrd_is_written(tmp_path, synthetic_ouster):
    rec = synthetic_ouster.write_ground_recording(
        tmp_path / "r.osf", 512, 1, np.eye(4) + np.diag([0, 0, 0, 0])
    )
    out = tmp_path / "seg"
    assert main(["segment", str(rec), "--out", str(out), "--sensor", "front", "--rrd",
                 "--mounts", str(_mounts(tmp_path, ["front"]))]) == 0  # fmt: skip
    assert (out / "segment.rrd").stat().st_size > 10_000


@pytest.mark.parametrize(
    "case, message",
    [
        ("missing", "no such file"),
        ("no_mount", "no mount for sensor 'other'"),
        ("rows", "sensor front is 64 x 1024, the model takes 128 x 512/1024/2048"),
        ("empty", "no complete frame"),
    ],
)
def test_a_recording_it_cannot_segment_is_one_line_and_exit_2(
    tmp_path, synthetic_ouster, capsys, case, message
):
    mounts = _mounts(tmp_path, ["front"])
    rec = tmp_path / "r.osf"
    sensor = "front"
    if case == "no_mount":
        sensor = "other"
        synthetic_ouster.write_ground_recording(rec, 512, 1, np.eye(4))
    elif case == "rows":  # a 64-row sensor (OS1-64 at 1024 x 10): the model has 128 rows
        synthetic_ouster.write_ground_recording(rec, 1024, 1, np.eye(4), rows=64)
    elif case == "empty":
        meta = synthetic_ouster.metadata(columns=512, rows=128)
        with ouster_io.OsfWriter(rec, [meta]):
            pass
    out = tmp_path / "seg"
    assert main(["segment", str(rec), "--out", str(out), "--sensor", sensor, "--mounts", str(mounts)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("forksense segment: ") and message in err[-1], err


def test_real_recordings_every_frame(shared_data, tmp_path, capsys):
    """Both genuine recordings: every complete frame of every sensor segmented."""
    for path, names in (
        (shared_data / "pose_delta_1_128.osf", "front,rear_down"),
        (shared_data / "OS-0-128-U1_v2.3.0_1024x10.pcap", "front"),
    ):
        with ouster_io.open_recording(path) as rec:
            complete = sum(1 for _ in rec)
        out = tmp_path / path.stem
        assert main(["segment", str(path), "--out", str(out), "--sensor", names]) == 0, (
            capsys.readouterr().err
        )
        assert len(list(out.glob("*.npz"))) == complete
