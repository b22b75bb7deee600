"""The viewer layout in code, saved as a blueprint file and read back with `rerun rrd print`."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from services.recorder import blueprint

RERUN = Path(sys.executable).with_name("rerun")
VIEW_ROW = re.compile(r"\[(2D|3D|TimeSeries|TextLog)\]\s*┆\s*\[([^\]]*)\]\s*┆\s*\[([^\]]*)\]")


def views_in(rbl: Path) -> set[tuple[str, str]]:
    """(view class, origin) of every view, from rerun's own table print of the blueprint."""
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(rbl)], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr
    out = subprocess.run([str(RERUN), "rrd", "print", "-vvv", str(rbl)], capture_output=True, text=True)
    return {(kind, origin) for kind, _name, origin in VIEW_ROW.findall(out.stdout)}


def test_layout_has_a_3d_scene_images_per_sensor_series_and_logs(tmp_path):
    rbl = tmp_path / "layout.rbl"
    blueprint.build(["left", "right"]).save("forksense", str(rbl))
    views = views_in(rbl)
    assert ("3D", "vehicle") in views
    for sensor in ("left", "right"):  # sensor ids come from config, never literals
        for kind in blueprint.IMAGE_KINDS:
            assert ("2D", f"images/{sensor}/{kind}") in views
    plots = ("safety", "speed", "steering_angle_rad", "perception_age_ms", "latency_ms", "sim_pose", "health")
    assert {("TimeSeries", f"plots/{name}") for name in plots} <= views  # each its own plot
    assert {("TextLog", "safety/log"), ("TextLog", "recorder/log")} <= views
    assert not any("front" in origin for _, origin in views)


def test_only_the_images_of_recorded_streams_get_a_view(tmp_path):
    """The frame stream (normals) is not recorded by default: no normals view that would stay empty."""
    from forksense.contracts import topics

    kinds = blueprint.image_kinds(s.name for s in topics.recorded())
    assert kinds == ("labels", "truth", "range", "reflectivity")
    rbl = tmp_path / "layout.rbl"
    blueprint.build(["front"], kinds).save("forksense", str(rbl))
    images = {origin for kind, origin in views_in(rbl) if kind == "2D"}
    assert images == {f"images/front/{k}" for k in kinds}
    assert blueprint.image_kinds(["segmentation", "frame"]) == ("labels", "normals")


def test_the_default_camera_is_above_and_behind_the_truck_looking_ahead():
    (x, _, z), (tx, _, tz) = blueprint.EYE_POSITION, blueprint.EYE_TARGET
    assert x < 0 < z and tx > 0 and tz == 0  # vehicle frame: x forward, z up
