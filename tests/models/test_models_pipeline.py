"""Data, training, export and evaluation end to end on a tiny synthetic yard (16 x 64 scans)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml

from forksense.contracts.modelcard import InputSpec, ModelCard, card_path, file_sha256
from models import commands
from models.config import ConfigError, TrainConfig, load_config
from models.data import DataError, SegmentationDataset, build_cache, stats_for
from models.evaluate import evaluate, load_model
from models.export import export
from models.train import CheckpointError, Trainer, load_checkpoint

SPEC = InputSpec(height=16, width=64)


def _cfg(root, out, **kw) -> TrainConfig:
    doc = {
        "backbone": "shufflenet_xs",
        "height": 16,
        "width": 64,
        "out_dir": str(out),
        "data": {"root": str(root), "crop_width": 32, "stats_frames": 4},
        "optim": {"batch_size": 2, "epochs": 1},
        **kw,
    }
    return TrainConfig.model_validate(doc)


def test_cache_and_dataset_items(tiny_kitti, tmp_path):
    entries = build_cache(tiny_kitti, "train", tmp_path / "cache", SPEC)
    assert len(entries) == 4 and all(e.direction == -1.0 for e in entries)
    again = build_cache(tiny_kitti, "train", tmp_path / "cache", SPEC)
    assert again == entries  # reused, not rebuilt
    spec = stats_for(entries, SPEC, 4)
    assert spec.std != (1.0,) * 8
    x, y = SegmentationDataset(entries, spec)[0]
    assert x.shape == (8, 16, 64) and y.shape == (16, 64) and x.dtype == torch.float32
    assert torch.all(x[:, y == 0] == 0)  # no return: exactly 0 after normalisation


def test_cache_max_frames_preprocesses_only_the_picked_frames(tiny_kitti, tmp_path):
    picked = build_cache(tiny_kitti, "train", tmp_path / "cache", SPEC, max_frames=2)
    assert [e.index for e in picked] == [0, 2]  # every ceil(4 / 2) = 2nd frame
    assert len(list((tmp_path / "cache" / "train_forward").glob("*_labels.npy"))) == 2
    full = build_cache(tiny_kitti, "train", tmp_path / "cache", SPEC)
    assert len(full) == 4  # another pick is another key: rebuilt, not the 2-frame cache


def test_missing_label_file_named_before_training(tiny_kitti, tmp_path):
    victim = tiny_kitti / "sequences" / "00" / "labels" / "000002.label"
    victim.unlink()
    with pytest.raises(DataError, match="000002.label"):
        Trainer(_cfg(tiny_kitti, tmp_path / "run"), progress=False)


def test_truncated_scan_named(tiny_kitti, tmp_path):
    victim = tiny_kitti / "sequences" / "00" / "velodyne" / "000001.bin"
    victim.write_bytes(victim.read_bytes()[:-16])
    with pytest.raises(DataError, match="000001.bin"):
        build_cache(tiny_kitti, "train", tmp_path / "cache", SPEC)


def test_config_unknown_key_rejected_naming_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"data": {"root": "x"}, "optim": {"learning_rate": 0.1}}))
    with pytest.raises(ConfigError, match=r"bad.yaml: optim.learning_rate: unknown key"):
        load_config(path)
    assert commands._train(type("A", (), {"config": path, "resume": False, "no_progress": True})) == 2


def test_corrupt_checkpoint_named(tmp_path, tiny_kitti):
    bad = tmp_path / "broken.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="broken.pt"):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="broken.pt"):
        Trainer(_cfg(tiny_kitti, tmp_path / "run", init={"checkpoint": str(bad)}), progress=False)


def test_tiny_training_lowers_the_loss(tiny_kitti, tmp_path):
    trainer = Trainer(_cfg(tiny_kitti, tmp_path / "run", data={"root": str(tiny_kitti), "crop_width": None}))
    x, y = next(iter(trainer.train_loader))
    losses = []
    trainer.model.train()
    for _ in range(25):
        loss = trainer.loss_fn(trainer.model(x), y)
        trainer.optimizer.zero_grad()
        loss.backward()
        trainer.optimizer.step()
        losses.append(loss.item())
    assert np.mean(losses[-3:]) < 0.7 * np.mean(losses[:3])


@pytest.mark.slow
def test_train_resume_export_evaluate(tiny_kitti, tmp_path):
    out = tmp_path / "run"
    cfg = _cfg(tiny_kitti, out)
    result = Trainer(cfg, progress=False).run()
    assert result["epochs"] == 1
    assert (out / "metrics.csv").exists() and (out / "curves.png").exists()
    # resume continues at the next epoch
    cfg2 = cfg.model_copy(update={"optim": cfg.optim.model_copy(update={"epochs": 2})})
    assert Trainer(cfg2, resume=True, progress=False).run()["epochs"] == 2
    # a second phase on other data: the best score restarts, the weights and the input spec do not
    assert Trainer(cfg2, resume=True, progress=False).best >= 0
    phase2 = Trainer(cfg2, resume=True, progress=False, new_validation=True)
    assert phase2.best == -1.0 and phase2.start_epoch == 2
    # fine-tune from it with a different class count: only the head's last layer is new
    ft = Trainer(_cfg(tiny_kitti, tmp_path / "ft", num_classes=5, init={"checkpoint": str(out / "best.pt")}))
    assert ft.new_params == ["head.2.bias", "head.2.weight"]
    # export: ORT equals PyTorch within 1e-4, card beside it
    onnx, card_file, diff = export(out / "last.pt", tmp_path / "m.onnx")
    assert diff < 1e-4
    card = ModelCard.load(card_file)
    assert card_file == card_path(onnx) and card.onnx_sha256 == file_sha256(onnx)
    assert card.input.mean == tuple(load_checkpoint(out / "last.pt")["input_spec"]["mean"])
    # evaluate the ONNX and the checkpoint: same scores
    a = evaluate(load_model(onnx), tiny_kitti, "test").result("onnx")
    b = evaluate(load_model(out / "last.pt"), tiny_kitti, "test").result("pt")
    assert (
        a["points"]
        == b["points"]
        == int(
            sum(
                np.count_nonzero(np.fromfile(p, np.uint32))
                for p in (tiny_kitti / "sequences" / "02" / "labels").glob("*.label")
            )
        )
    )
    assert a["miou"] == pytest.approx(b["miou"], abs=0.5)
    assert set(a) >= {"miou", "accuracy", "iou", "points"}
    json.dumps(a)


def test_focus_crops_contain_the_rare_class(tiny_kitti, tmp_path):
    from models.augment import AugmentConfig, augment

    entries = build_cache(tiny_kitti, "train", tmp_path / "cache", SPEC)
    from models.data import load_cached

    p, labels = load_cached(entries[0])
    cfg = AugmentConfig(crop_width=16, focus_classes=(3,), focus_probability=1.0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        _, lab = augment(p, labels, cfg, rng, -1.0)
        assert lab.shape == (16, 16) and (lab == 3).any()


def test_auto_class_weights_favour_rare_classes(tiny_kitti, tmp_path):
    from models.train import auto_class_weights

    entries = build_cache(tiny_kitti, "train", tmp_path / "cache", SPEC)
    w = auto_class_weights(entries, 10)
    assert w[0] == 0 and w[3] > w[5]  # person rarer than driveable ground


def test_shipped_configs_are_valid():
    from pathlib import Path

    configs = sorted((Path(__file__).resolve().parents[2] / "models" / "configs").glob("*.yaml"))
    assert configs
    for path in configs:
        load_config(path)
