"""The PNG of a recording, the `forksense recorder` commands and the shipped recorder configs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from forksense.config import ConfigError, load
from forksense.contracts.classes import BY_NAME
from services.cli import main as cli
from services.recorder import sample
from services.recorder.config import RecorderConfig
from services.recorder.dispatch import MessageLogger

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("snap") / "recording.rrd"
    rec = rr.RecordingStream("forksense_test", recording_id="snap")
    rec.save(str(path))
    logger = MessageLogger(rec, RecorderConfig())
    logger.log_static()
    for key, payload in sample.sequence(frames=6, rows=32, cols=256):
        logger.handle(key, payload)
    rec.flush()
    rec.disconnect()
    return path


def has_colour(png: np.ndarray, rgb: tuple[int, int, int], tol: int = 12) -> bool:
    pixels = (png[..., :3] * 255).astype(int)
    return bool(np.any(np.all(np.abs(pixels - np.asarray(rgb)) <= tol, axis=-1)))


def test_snapshot_command_draws_the_classes_and_the_fields(recording, tmp_path):
    import matplotlib.image

    out = tmp_path / "snap.png"
    assert cli(["recorder", "snapshot", str(recording), "--out", str(out)]) == 0
    png = matplotlib.image.imread(out)
    assert png.shape[0] > 400 and png.shape[1] > 800
    for name in ("person", "car", "vegetation", "building", "lane_marking"):
        assert has_colour(png, BY_NAME[name].color), name
    assert has_colour(png, (255, 165, 0), tol=2)  # the slow field outline (matplotlib "orange")


def test_snapshot_of_a_missing_file_is_exit_2(tmp_path, capsys):
    assert cli(["recorder", "snapshot", str(tmp_path / "none.rrd")]) == 2
    assert "no such file" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["recorder.yaml", "recorder_full.yaml"])
def test_shipped_configs_validate(name):
    cfg = load(RecorderConfig, REPO / "deploy" / "config" / name)
    assert cfg.file is not None and cfg.grpc is None


def test_unknown_key_is_a_one_line_error_naming_the_file(tmp_path):
    bad = tmp_path / "recorder.yaml"
    bad.write_text("file:\n  path: x.rrd\n  rotate_gb: 1\n")
    with pytest.raises(ConfigError, match=r"recorder.yaml: file.rotate_gb: unknown key"):
        load(RecorderConfig, bad)


def test_safety_events_are_drawn_at_their_times():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from services.recorder.snapshot import Row, _series

    s = 1_000_000_000
    speed = [Row(k * s, k, {"Scalars:scalars": np.array([0.3])}) for k in range(10)]
    events = [Row(2 * s, 0, {"TextLog:text": ["STOP person"]}), Row(7 * s, 1, {"TextLog:text": ["DRIVE"]})]
    fig, ax = plt.subplots()
    _series(ax, {"/plots/speed/speed_mps": speed, "/safety/log": events})
    placed = {t.get_text(): t.xy[0] for t in ax.texts}
    plt.close(fig)
    assert placed == {"STOP person": 2.0, "DRIVE": 7.0}
