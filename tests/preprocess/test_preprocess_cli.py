"""`forksense preprocess`: recordings and KITTI folders to .npz files with the contract's arrays."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from ouster.sdk import core

from forksense.lidar import kitti
from forksense.lidar.geometry import mount_transform, transform_points
from forksense.lidar.preprocessing import NPZ_ARRAYS
from services.cli import main


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        assert sorted(z.files) == sorted(NPZ_ARRAYS)
        return {k: z[k] for k in z.files}


def test_pcap_to_npz_in_the_vehicle_frame(shared_data, tmp_path, capsys):
    pcap = shared_data / "OS-0-128-U1_v2.3.0_1024x10.pcap"
    assert main(["preprocess", str(pcap), "--out", str(tmp_path), "--sensor", "front"]) == 0
    files = sorted(tmp_path.glob("*.npz"))
    assert len(files) == 1 and "wrote 1 frames" in capsys.readouterr().out
    a = _arrays(files[0])
    assert a["x"].shape == (128, 1024) and a["valid"].dtype == bool and a["valid"].mean() > 0.2
    assert all(np.isfinite(v).all() for v in a.values())
    # the same frame read independently through ouster-sdk
    info = core.SensorInfo((shared_data / "OS-0-128-U1_v2.3.0_1024x10.json").read_text())
    from ouster.sdk import open_source

    src = open_source(str(pcap), meta=[str(shared_data / "OS-0-128-U1_v2.3.0_1024x10.json")])
    frame = next(f for fs in src for f in fs if f is not None)
    src.close()
    rng = frame.field(core.ChanField.RANGE)
    expected = transform_points(core.destagger(info, core.XYZLut(info)(rng)), mount_transform((1.3, 0, 2.3)))
    v = a["valid"]
    np.testing.assert_allclose(np.stack([a["x"], a["y"], a["z"]], -1)[v], expected[v], atol=1e-4)
    assert (tmp_path / "preprocess.json").exists()


def test_kitti_folder_uses_its_extrinsics(tmp_path):
    h, w = 16, 64
    xyz = np.zeros((h, w, 3), np.float32)
    xyz[:, :, 0] = 5.0
    xyz[:, :, 1] = np.linspace(-1, 1, w)[None]
    xyz[:, :, 2] = np.linspace(1, -1, h)[:, None]
    ext = mount_transform((1.0, 0.0, 2.0), (0, 0, 90))
    kitti.write_sequence_meta(tmp_path / "data", 0, "front", "", ext, run=0, split="train", height=h, width=w)
    kitti.write_scan(tmp_path / "data", 0, 0, xyz, np.full((h, w), 40, np.uint8), None)
    assert main(["preprocess", str(tmp_path / "data"), "--out", str(tmp_path / "out")]) == 0
    a = _arrays(tmp_path / "out" / "00_front_000000.npz")
    assert a["valid"].all()
    np.testing.assert_allclose(a["y"], 5.0, atol=1e-5)  # sensor x (5 m) is vehicle y after the 90 deg yaw
    np.testing.assert_allclose(a["x"], 1.0 - xyz[:, :, 1], atol=1e-5)
    np.testing.assert_allclose(a["reflectivity"], 40.0, atol=0.5)
    assert (np.abs(a["ny"]) > 0.99).sum() > 0.8 * h * w  # the wall faces the sensor


def test_unreadable_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["preprocess", str(tmp_path / "none.pcap"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "none.pcap" in err
    (tmp_path / "bad.yaml").write_text("mounts: {front: {xyz_m: [1, 2]}}\n")
    args = ["preprocess", str(tmp_path / "none.pcap"), "--out", str(tmp_path / "o"), "--sensor", "front"]
    assert main([*args, "--mounts", str(tmp_path / "bad.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.yaml" in err and "xyz_m" in err
    assert main([*args[:-1], "side"]) == 2
    assert "no mount for sensor 'side'" in capsys.readouterr().err


def test_normal_settings_come_from_the_model_card(tmp_path, capsys):
    import json

    from forksense.contracts.modelcard import InputSpec, ModelCard

    h, w = 16, 64
    xyz = np.zeros((h, w, 3), np.float32)
    xyz[:, :, 0] = np.where(np.arange(w) % 2 == 0, 5.0, 5.3)[None]  # 0.3 m steps between columns
    xyz[:, :, 1] = np.linspace(-1, 1, w)[None]
    xyz[:, :, 2] = np.linspace(1, -1, h)[:, None]
    kitti.write_sequence_meta(
        tmp_path / "d", 0, "front", "", np.eye(4), run=0, split="train", height=h, width=w
    )
    kitti.write_scan(tmp_path / "d", 0, 0, xyz, np.full((h, w), 40, np.uint8), None)
    card = tmp_path / "m.card.json"
    ModelCard(name="m", backbone="x", input=InputSpec(normals_max_jump_m=0.05, normals_rel_jump=0.0)).save(
        card
    )
    normals_valid = {}
    for name, extra in (("default", []), ("card", ["--model-card", str(card)])):
        assert main(["preprocess", str(tmp_path / "d"), "--out", str(tmp_path / name), *extra]) == 0
        used = json.loads((tmp_path / name / "preprocess.json").read_text())["normals"]
        a = _arrays(tmp_path / name / "00_front_000000.npz")
        normals_valid[name] = float((np.abs(a["nx"]) + np.abs(a["ny"]) + np.abs(a["nz"]) > 0).mean())
        assert used["normals"] == "forward"
        assert used["max_jump_m"] == (0.05 if name == "card" else InputSpec().normals_max_jump_m)
    assert normals_valid["card"] < normals_valid["default"], normals_valid  # 0.3 m steps: no normal
    (tmp_path / "bad.card.json").write_text("{")
    args = ["preprocess", str(tmp_path / "d"), "--out", str(tmp_path / "x"), "--model-card"]
    assert main([*args, str(tmp_path / "bad.card.json")]) == 2
    assert "bad.card.json" in capsys.readouterr().err
