"""The demo's latency histogram beside summary.json."""

from __future__ import annotations

import json

from services.launcher.latency_plot import write_histogram


def test_histogram_of_each_stage_and_end_to_end(tmp_path):
    raw = {
        "stage_ms": {"inference": [510.0, 530.0, 700.0], "safety": [3.0, 4.0]},
        "end_to_end_ms": [600.0, 900.0],
    }
    (tmp_path / "latency.json").write_text(json.dumps(raw))
    png = write_histogram(tmp_path / "latency.json", tmp_path / "latency.png")
    assert png is not None and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_no_samples_no_picture(tmp_path):
    (tmp_path / "latency.json").write_text(json.dumps({"stage_ms": {}, "end_to_end_ms": []}))
    assert write_histogram(tmp_path / "latency.json", tmp_path / "latency.png") is None
    assert not (tmp_path / "latency.png").exists()
