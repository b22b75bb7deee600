"""The shipped preprocess configs: valid, mounted from the mounts file, equal to the inference input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from forksense.config import ConfigError, load, read_yaml
from forksense.contracts.modelcard import InputSpec, ModelCard
from forksense.lidar.geometry import mount_transform
from forksense.lidar.mounts import MountsError, mount_of
from services.preprocess.config import PreprocessConfig, check_card

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "config"
CONFIGS = {"front": DEPLOY / "preprocess_front.yaml", "rear_down": DEPLOY / "preprocess_rear_down.yaml"}


@pytest.mark.parametrize("sensor", list(CONFIGS))
def test_shipped_configs_load_and_name_their_sensor(sensor):
    cfg = load(PreprocessConfig, CONFIGS[sensor])
    assert cfg.sensor == sensor
    T = cfg.mount.transform()
    assert T.shape == (4, 4) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))


@pytest.mark.parametrize("sensor", list(CONFIGS))
def test_mounts_come_from_the_mounts_file(sensor):
    cfg = load(PreprocessConfig, CONFIGS[sensor])
    np.testing.assert_array_equal(cfg.mount.transform(), mount_of(sensor).transform())


def test_input_equals_the_inference_config():
    inference = InputSpec.model_validate(read_yaml(DEPLOY / "inference.yaml")["input"])
    for path in CONFIGS.values():
        assert load(PreprocessConfig, path).input == inference, path.name


def test_mount_convention_rear_sensor_looks_back_and_down():
    T = load(PreprocessConfig, CONFIGS["rear_down"]).mount.transform()
    forward_axis = T[:3, :3] @ [1, 0, 0]
    assert forward_axis[0] < -0.5 and forward_axis[2] < -0.5  # backwards, 35 deg down
    np.testing.assert_allclose(
        mount_transform((0, 0, 0), (0, 90, 0))[:3, :3] @ [1, 0, 0], [0, 0, -1], atol=1e-12
    )


def test_bad_configs_are_one_line_errors(tmp_path):
    bad = tmp_path / "p.yaml"
    bad.write_text("sensor: front\nmount: {xyz_m: [0, 0, 2]}\n")  # mounts live in the mounts file only
    with pytest.raises(ConfigError, match="mount: unknown key"):
        load(PreprocessConfig, bad)
    mounts = tmp_path / "mounts.yaml"
    mounts.write_text("mounts: {front: {matrix: [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}}\n")
    bad.write_text(f"sensor: front\nmounts_file: {mounts}\n")
    with pytest.raises(ConfigError, match="orthonormal"):
        load(PreprocessConfig, bad)
    mounts.write_text("mounts: {front: {xyz_m: [1, 0, 2]}}\n")
    bad.write_text(f"sensor: side\nmounts_file: {mounts}\n")
    with pytest.raises(ConfigError, match="no mount for sensor 'side'"):
        load(PreprocessConfig, bad)
    with pytest.raises(MountsError, match="no such file"):
        mount_of("front", tmp_path / "none.yaml")


def test_model_card_must_match_the_input(tmp_path):
    card = tmp_path / "m.card.json"
    ModelCard(name="m", backbone="x", input=InputSpec(width=1024)).save(card)
    with pytest.raises(ConfigError, match="width"):
        check_card(PreprocessConfig(model_card=card))
    check_card(PreprocessConfig(model_card=card, input=InputSpec(width=1024)))
