"""`forksense inspect`: genuine recordings, synthetic OSF/pcap/KITTI, and one-line errors with exit 2."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

from forksense.lidar import kitti, ouster_io
from forksense.paths import SHIPPED_MODELS_DIR
from services import cli


def _inspect_json(path, capsys) -> dict:
    assert cli.main(["inspect", "--json", str(path)]) == 0
    return json.loads(capsys.readouterr().out)


def test_genuine_osf(shared_data, capsys):
    out = _inspect_json(shared_data / "pose_delta_1_128.osf", capsys)
    assert out["frames"] == 2 and out["format"] == "osf"
    assert [(s["product"], s["columns"], s["rows"], s["fps"]) for s in out["sensors"]][0] == (
        "OS-0-128",
        2048,
        128,
        10,
    )
    assert 0.42 <= out["valid_return_fraction"] <= 0.54


def test_genuine_pcap(shared_data, capsys):
    out = _inspect_json(shared_data / "OS-0-128-U1_v2.3.0_1024x10.pcap", capsys)
    assert out["frames"] == 1 and out["sensors"][0]["columns"] == 1024
    assert out["sensors"][0]["serial"] == "122150000150"


def test_synthetic_osf_valid_fraction_exact(tmp_path, capsys, synthetic_ouster):
    meta = synthetic_ouster.metadata()
    scans = [synthetic_ouster.scan(meta, k) for k in range(4)]
    with ouster_io.OsfWriter(tmp_path / "s.osf", [meta]) as w:
        for s in scans:
            w.write(0, s)
    out = _inspect_json(tmp_path / "s.osf", capsys)
    expected = sum(np.count_nonzero(s.range_mm) for s in scans) / sum(s.range_mm.size for s in scans)
    assert out["frames"] == 4 and out["valid_return_fraction"] == pytest.approx(expected)
    assert out["sensors"][0]["serial"] == "992200000001"


def test_kitti_folder(tmp_path, capsys):
    xyz = np.zeros((4, 8, 3), np.float32)
    xyz[:2] = 1.0  # half the pixels have a return
    meta = json.dumps({"lidar_data_format": {"pixels_per_column": 4, "columns_per_frame": 8, "fps": 10}})
    kitti.write_sequence_meta(tmp_path, 0, "front", meta, np.eye(4), run=0, split="train")
    for i in range(3):
        kitti.write_scan(tmp_path, 0, i, xyz, np.zeros((4, 8), np.uint8), np.zeros((4, 8), np.uint8))
    out = _inspect_json(tmp_path, capsys)
    assert out["frames"] == 3 and out["format"] == "kitti" and out["valid_return_fraction"] == 0.5
    assert out["sensors"][0]["rows"] == 4 and out["sensors"][0]["fps"] == 10


def test_human_output(shared_data, capsys):
    assert cli.main(["inspect", str(shared_data / "pose_delta_1_128.osf")]) == 0
    assert "2 complete frames" in capsys.readouterr().out


def _truncated_copy(shared_data, tmp_path, name):
    src = shared_data / name
    dst = tmp_path / name
    dst.write_bytes(src.read_bytes()[: src.stat().st_size // 40])
    if dst.suffix == ".pcap":
        shutil.copy(src.with_suffix(".json"), dst.with_suffix(".json"))
    return dst


@pytest.mark.parametrize("name", ["pose_delta_1_128.osf", "OS-0-128-U1_v2.3.0_1024x10.pcap"])
def test_truncated_copy_exit_2(shared_data, tmp_path, capsys, name):
    path = _truncated_copy(shared_data, tmp_path, name)
    assert cli.main(["inspect", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("forksense inspect: ") and str(path) in err and "\n" not in err


@pytest.mark.parametrize("name", ["garbage.osf", "garbage.pcap", "garbage.bin", "folder_without_sequences"])
def test_garbage_exit_2(tmp_path, capsys, name, synthetic_ouster):
    path = tmp_path / name
    if name.startswith("folder"):
        path.mkdir()
    else:
        path.write_bytes(os.urandom(3000))
        path.with_suffix(".json").write_text(synthetic_ouster.metadata())
    assert cli.main(["inspect", "--json", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and str(path) in captured.err and captured.err.count("\n") == 1


@pytest.mark.parametrize("columns, rows, fits", [(1024, 128, True), (2048, 128, True), (1024, 64, False)])
def test_inspect_says_whether_the_sensor_fits_the_model(
    tmp_path, capsys, synthetic_ouster, columns, rows, fits
):
    path = synthetic_ouster.write_ground_recording(tmp_path / "r.pcap", columns, 1, np.eye(4), rows=rows)
    assert cli.main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    takes = "the model takes 128 x 512/1024/2048"
    shipped = sorted(p.name for p in SHIPPED_MODELS_DIR.glob("*.onnx") if not p.stem.endswith("_int8"))
    want = f"fits {shipped[0]} (takes 128 x 512/1024/2048)" if fits else f"is {rows} x {columns}, {takes}"
    assert want in out


def test_pcap_without_json_names_the_flag(tmp_path, capsys, synthetic_ouster):
    path = synthetic_ouster.write_ground_recording(tmp_path / "r.pcap", 512, 1, np.eye(4))
    path.with_suffix(".json").rename(tmp_path / "elsewhere.json")
    assert cli.main(["inspect", str(path)]) == 2
    assert "give it with --meta" in capsys.readouterr().err
    assert cli.main(["inspect", str(path), "--meta", str(tmp_path / "elsewhere.json")]) == 0


def test_an_empty_osf_and_a_damaged_one_say_which(tmp_path, capsys, synthetic_ouster):
    empty = tmp_path / "empty.osf"
    with ouster_io.OsfWriter(empty, [synthetic_ouster.metadata(columns=512)]):
        pass
    good = synthetic_ouster.write_ground_recording(tmp_path / "good.osf", 512, 3, np.eye(4))
    data = bytearray(good.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 64] = bytes(64)  # a damaged chunk: its CRC no longer matches
    damaged = tmp_path / "damaged.osf"
    damaged.write_bytes(bytes(data))
    assert cli.main(["inspect", str(empty)]) == 2
    assert "an empty recording" in capsys.readouterr().err
    assert cli.main(["inspect", str(damaged)]) == 2
    assert "damaged" in capsys.readouterr().err
