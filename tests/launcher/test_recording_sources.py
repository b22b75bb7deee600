"""Recordings as the demo's sensors and the pre-flight that checks every input before anything starts."""

from __future__ import annotations

from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest

from forksense.config import ConfigError
from forksense.lidar.geometry import mount_transform
from services.launcher import sources
from services.launcher.graph import load_graph
from services.launcher.preflight import preflight
from services.launcher.run import demo_adjust, prepare_demo, shipped_model

MOUNT = mount_transform((1.2, 0, 1.9), (0, 8, 0))


def _args(**kw) -> Namespace:
    base = {"recording": None, "mounts": None, "loop": False, "rate": 1.0, "original_stamps": False}
    return Namespace(**{**base, **kw})


def test_parse_recordings(tmp_path):
    a, b = tmp_path / "a.osf", tmp_path / "b.pcap"
    got = sources.parse_recordings(f"front={a},rear_down={b}")
    assert [(r.sensor, r.path, r.sensor_index) for r in got] == [("front", a, 0), ("rear_down", b, 0)]
    same = sources.parse_recordings(f"front={a},rear_down={a}")  # one two-sensor file: its sensors in order
    assert [r.sensor_index for r in same] == [0, 1]
    assert sources.parse_recordings(f"rear_down={a}@1")[0].sensor_index == 1


@pytest.mark.parametrize(
    "text, message",
    [
        ("front", "expected SENSOR=FILE"),
        ("front=a.osf@x", "not a sensor index"),
        ("front=a,front=b", "named twice"),
    ],
)
def test_bad_recording_flag_is_one_line(text, message):
    with pytest.raises(ConfigError, match=message):
        sources.parse_recordings(text)


def test_apply_recordings_rewires_ingest_and_drops_unnamed_sensors(tmp_path):
    graph = load_graph("deploy/graphs/demo.yaml")
    kept = sources.apply_recordings(
        graph, sources.parse_recordings(f"front={tmp_path / 'a.osf'}"), loop=False
    )
    names = [s.name for s in graph.services]
    assert kept == ["front"] and "ingest_rear_down" not in names and "preprocess_rear_down" not in names
    ingest = next(s for s in graph.services if s.name == "ingest_front")
    assert ingest.set["source"]["kind"] == "recording" and ingest.set["source"]["restamp"] is True
    assert not any(k.startswith("source.") for k in ingest.set)  # the simulator's keys are gone
    assert ingest.restart.policy == "on-failure"  # a finished recording is not restarted
    inference = next(s for s in graph.services if s.name == "inference")
    assert inference.set["pairing.sensors"] == ["front"]
    with pytest.raises(ConfigError, match="names sensor 'left'"):
        sources.apply_recordings(
            load_graph("deploy/graphs/demo.yaml"), sources.parse_recordings("left=a.osf")
        )


def _recordings(tmp_path, synthetic_ouster, rows_rear: int = 128):
    front = synthetic_ouster.write_ground_recording(tmp_path / "front.osf", 1024, 3, MOUNT)
    rear = synthetic_ouster.write_ground_recording(tmp_path / "rear.pcap", 2048, 3, MOUNT, rows=rows_rear)
    return f"front={front},rear_down={rear}"


def test_demo_with_recordings_passes_preflight(tmp_path, synthetic_ouster):
    rec = _recordings(tmp_path, synthetic_ouster)
    d = prepare_demo(tmp_path / "out", shipped_model(), adjust=demo_adjust(_args(recording=rec, loop=True)))
    preflight(d.graph, "deploy/graphs/demo.yaml", d.model)  # starts nothing
    ingest = {s.name: s.set["source"] for s in d.graph.services if s.name.startswith("ingest_")}
    assert ingest["ingest_front"]["path"].endswith("front.osf") and ingest["ingest_rear_down"]["loop"] is True


def test_a_mode_the_model_does_not_take_is_refused_before_start(tmp_path, synthetic_ouster):
    rec = _recordings(tmp_path, synthetic_ouster, rows_rear=64)
    d = prepare_demo(tmp_path / "out", shipped_model(), adjust=demo_adjust(_args(recording=rec)))
    with pytest.raises(ConfigError) as err:
        preflight(d.graph, "demo.yaml", d.model)
    msg = str(err.value)
    assert "\n" not in msg and "service ingest_rear_down" in msg
    assert "is 64 x 2048, the model takes 128 x 512/1024/2048" in msg


@pytest.mark.parametrize("what", ["recording", "scenario", "model", "model_card"])
def test_missing_or_bad_inputs_are_refused_before_start(tmp_path, synthetic_ouster, what):
    rec, scenario, model = (
        _recordings(tmp_path, synthetic_ouster),
        "deploy/scenarios/default.yaml",
        shipped_model(),
    )
    if what == "recording":
        rec = f"front={tmp_path / 'missing.osf'}"
    elif what == "scenario":
        scenario = str(tmp_path / "missing.yaml")
    elif what == "model":
        model = tmp_path / "m.onnx"
        model.write_text("not an onnx file")
        (tmp_path / "m.card.json").write_text(
            Path(str(shipped_model()).replace(".onnx", ".card.json")).read_text()
        )
    else:
        model = tmp_path / "nocard.onnx"
        model.write_bytes(shipped_model().read_bytes())
    with pytest.raises(ConfigError) as err:
        d = prepare_demo(tmp_path / "out", model, scenario, adjust=demo_adjust(_args(recording=rec)))
        preflight(d.graph, "demo.yaml", d.model)
    msg = str(err.value)
    assert "\n" not in msg
    want = {"recording": "missing.osf: no such file", "scenario": "missing.yaml: no such scenario file",
            "model": "m.onnx", "model_card": "nocard.card.json is missing"}[what]  # fmt: skip
    assert want in msg, msg


def test_demo_cli_refuses_before_starting(tmp_path, capsys):
    from services.cli import main

    code = main(["demo", "--recording", f"front={tmp_path / 'missing.osf'}", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("forksense demo: ") and "missing.osf" in err[0]
    assert not (tmp_path / "o" / "logs").exists() or not list((tmp_path / "o" / "logs").glob("*.log"))


def test_shipped_graphs_load():
    for name in ("recording", "live"):
        graph = load_graph(f"deploy/graphs/{name}.yaml")
        assert {s.name for s in graph.services} >= {
            "ingest_front",
            "ingest_rear_down",
            "inference",
            "recorder",
        }


def test_mounts_go_to_every_preprocess_and_the_recorder(tmp_path):
    graph = load_graph("deploy/graphs/demo.yaml")
    sources.apply_mounts(graph, tmp_path / "m.yaml")
    users = [s for s in graph.services if "mounts_file" in s.set]
    assert {s.module for s in users} == {"services.preprocess.service", "services.recorder.service"}
    assert np.all([s.set["mounts_file"] == str((tmp_path / "m.yaml").resolve()) for s in users])
