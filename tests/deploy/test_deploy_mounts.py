"""deploy/config/mounts.yaml is the one source of sensor extrinsics: the simulator (ingest), the
preprocess service and the recorder, each loaded from its shipped config, use exactly its poses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from forksense import paths
from forksense.config import load
from forksense.lidar import mounts
from forksense.lidar.geometry import mount_transform
from services.ingest.config import IngestSettings
from services.ingest.sim.simulator import SimConfig, YardSimulator, default_mounts
from services.preprocess.config import PreprocessConfig
from services.recorder.config import RecorderConfig

CONFIG = mounts.REPO_ROOT / "deploy" / "config"
SENSORS = ("front", "rear_down")
# The simulator's poses as they were before the file existed (written out, not read from the code).
EXPECTED = {
    "front": mount_transform((1.3, 0.0, 2.3), (0.0, 0.0, 0.0)),
    "rear_down": mount_transform((-0.7, 0.0, 2.3), (0.0, 35.0, 180.0)),
}


def test_mounts_file_holds_the_simulators_poses():
    assert mounts.REPO_ROOT == paths.REPO_ROOT == Path(__file__).resolve().parents[2]
    got = {s: m.transform() for s, m in mounts.load_mounts().items()}
    assert set(got) == set(SENSORS)
    for s in SENSORS:
        np.testing.assert_allclose(got[s], EXPECTED[s], atol=1e-12)


@pytest.mark.parametrize("sensor", SENSORS)
def test_simulator_preprocess_and_recorder_agree(sensor):
    ingest = load(IngestSettings, CONFIG / f"ingest_{sensor}.yaml")
    src = ingest.source
    sim_cfg = SimConfig(columns=512, rows=32, backend="numpy", sensors=default_mounts(src.mounts_file))
    sim = YardSimulator(sim_cfg, seed=0)
    pre = load(PreprocessConfig, CONFIG / f"preprocess_{sensor}.yaml")
    rec = load(RecorderConfig, CONFIG / "recorder.yaml")
    for T in (sim.sensors[sensor].extrinsics, pre.mount.transform(), rec.extrinsics[sensor]):
        np.testing.assert_allclose(T, EXPECTED[sensor], atol=1e-12)
    np.testing.assert_allclose(SimConfig().sensors[SENSORS.index(sensor)].transform(), EXPECTED[sensor])


def test_no_other_config_carries_its_own_extrinsics():
    for path in CONFIG.glob("*.yaml"):
        if path.name == "mounts.yaml":
            continue
        text = yaml.safe_dump(yaml.safe_load(path.read_text()))
        for key in ("extrinsics", "mount:", "xyz_m", "rpy_deg", "matrix"):
            assert key not in text, (path.name, key)


def test_relative_mounts_file_is_taken_from_the_repo_root(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert mounts.resolve("deploy/config/mounts.yaml") == CONFIG / "mounts.yaml"
    assert set(mounts.load_mounts("deploy/config/mounts.yaml")) == set(SENSORS)
