"""Payloads as they come off Zenoh -> MessageLogger -> .rrd, read back with rerun's reader."""

from __future__ import annotations

import numpy as np
import pytest
import rerun as rr
import yaml

from forksense.contracts import messages as m
from forksense.contracts import topics
from forksense.contracts.codec import decode, to_tensor
from services.recorder import sample, snapshot
from services.recorder.config import RecorderConfig
from services.recorder.dispatch import MessageLogger, reason_names, reason_text

FRAMES = 6


def small_sequence(frames: int = FRAMES) -> list[tuple[str, bytes]]:
    return list(sample.sequence(frames=frames, rows=16, cols=64, safety_per_frame=5))


def sample_mounts(folder) -> str:
    """A mounts file with the sample's own sensor poses (its synthetic scans are cast from those)."""
    path = folder / "mounts.yaml"
    path.write_text(
        yaml.safe_dump({"mounts": {k: {"matrix": v.tolist()} for k, v in sample.EXTRINSICS.items()}})
    )
    return str(path)


def run_logger(path, payloads, **cfg_fields):
    cfg = RecorderConfig(mounts_file=sample_mounts(path.parent), **cfg_fields)
    rec = rr.RecordingStream("forksense_test", recording_id="dispatch")
    rec.save(str(path))
    logger = MessageLogger(rec, cfg)
    logger.log_static()
    results = [logger.handle(k, p) for k, p in payloads]
    rec.flush()
    rec.disconnect()
    return logger, results, snapshot.read(path)


def field_changes(commands: list[m.SafetyCommand]) -> int:
    """How often the recorder draws the fields: the first command and each change of what is drawn."""
    drawn = [
        (c.stop_field_length_m, c.slow_field_length_m, c.field_width_m, c.steering_angle_rad, c.state)
        for c in commands
    ]
    return sum(1 for i, d in enumerate(drawn) if i == 0 or d != drawn[i - 1])


def test_fields_are_drawn_again_when_they_change_and_in_every_new_file(tmp_path):
    cmds = [sample.safety_command(sample.T0_NS + i, i + 1, person_x_m=30.0, speed_mps=1.0) for i in range(6)]
    for c in cmds[3:]:
        c.steering_angle_rad = -0.2  # a turn from the 4th on: new polygons once
    cmds[5].state = m.SafetyState.Value("SAFETY_STATE_STOP")  # the stop field becomes the active one
    full = {"every_nth": dict.fromkeys(topics.BY_NAME, 1)}
    logger, _, ent = run_logger(
        tmp_path / "r.rrd", [("fk/fk1/safety/command", c.SerializeToString()) for c in cmds], decimation=full
    )
    rows = ent["/vehicle/fields/stop"]
    assert [r.capture_ns for r in rows] == [cmds[i].header.stamp_ns for i in (0, 3, 5)]
    assert len(ent["/plots/speed/speed_cap_mps"]) == 6
    drawn = logger._drawn_fields
    logger.log_static()  # what the sinks call for each new file: the next command draws them again
    assert drawn is not None and logger._drawn_fields is None


def test_every_stream_lands_on_its_entities_at_its_capture_time(tmp_path):
    payloads = small_sequence()
    full = {"every_nth": dict.fromkeys(topics.BY_NAME, 1), "points_every_nth": 1}
    logger, results, ent = run_logger(tmp_path / "r.rrd", payloads, decimation=full)
    assert all(results)
    for sensor in ("front", "rear_down"):
        for kind in ("labels", "truth", "range", "reflectivity", "normals"):
            assert len(ent[f"/images/{sensor}/{kind}"]) == FRAMES, (sensor, kind)
        points = snapshot.points(ent, sensor)
        stamps = [
            decode(m.Segmentation, p).header.stamp_ns
            for k, p in payloads
            if k == topics.stream("segmentation").format(vehicle="fk1", sensor=sensor)
        ]
        assert [t for t, _, _ in points] == stamps
        seg = decode(
            m.Segmentation,
            payloads[[k for k, _ in payloads].index(f"fk/fk1/perception/{sensor}/segmentation")][1],
        )
        assert len(points[0][1]) == seg.point_labels.shape[0]
    assert len(ent["/plots/speed/speed_mps"]) == FRAMES * 5
    commands = [decode(m.SafetyCommand, p) for k, p in payloads if k.endswith("/safety/command")]
    assert len(ent["/vehicle/fields/stop"]) == field_changes(commands) < len(commands) == FRAMES * 5
    assert len(ent["/plots/speed/speed_cap_mps"]) == FRAMES * 5  # every command's values all the same
    assert "/recorder/config" in ent and "/recorder/log" not in ent
    assert logger.counters["logged:safety_command"] == FRAMES * 5


def test_images_read_back_equal_to_what_was_sent(tmp_path):
    payloads = small_sequence(1)
    _, _, ent = run_logger(tmp_path / "r.rrd", payloads)
    seg = decode(m.Segmentation, dict(payloads)["fk/fk1/perception/front/segmentation"])
    labels = np.frombuffer(seg.labels.data, np.uint8).reshape(16, 64)
    np.testing.assert_array_equal(snapshot.image(ent["/images/front/labels"][0], "SegmentationImage"), labels)
    scan = decode(m.LidarScan, dict(payloads)["fk/fk1/lidar/front/scan"])
    range_mm = np.frombuffer(scan.range_mm.data, np.uint32).reshape(16, 64)
    got_m = snapshot.depth_m(ent["/images/front/range"][0])
    np.testing.assert_allclose(got_m, range_mm * 1e-3, rtol=1e-6)
    assert snapshot.image(ent["/images/front/range"][0], "DepthImage").dtype == np.uint32  # exact mm


def test_default_decimation_thins_streams_but_keeps_every_safety_state_change(tmp_path):
    payloads = small_sequence()
    logger, _, ent = run_logger(tmp_path / "r.rrd", payloads)
    states = [decode(m.SafetyCommand, p).state for k, p in payloads if k.endswith("/safety/command")]
    changes = 1 + sum(a != b for a, b in zip(states, states[1:], strict=False))
    assert changes >= 3  # the sample walks a person in: DRIVE -> SLOW -> STOP
    log_lines = [r.values["TextLog:text"][0] for r in ent["/safety/log"]]
    assert len(log_lines) == changes
    assert log_lines[0].startswith("DRIVE") and log_lines[-1].startswith("STOP: PERSON_STOP")
    assert len(ent["/vehicle/points/front"]) == FRAMES // 2  # segmentation every 2nd
    assert logger.counters["decimated:segmentation"] == FRAMES  # both sensors, every other one
    n_front = len(snapshot.points(ent, "front")[0][1])
    seg = decode(m.Segmentation, dict(payloads)["fk/fk1/perception/front/segmentation"])
    assert n_front == -(-seg.point_labels.shape[0] // 4)


def test_undecodable_payload_is_a_textlog_line_and_a_counter(tmp_path):
    good = small_sequence(1)
    bad = [("fk/fk1/safety/command", b"\x0a\xff\xff\xff"), ("fk/fk1/unknown/thing", b"x")]
    logger, results, ent = run_logger(tmp_path / "r.rrd", good[:3] + bad + good[3:])
    assert results.count(False) == 2
    assert logger.counters["malformed:safety_command"] == 1
    assert logger.counters["unknown_key"] == 1
    lines = [r.values["TextLog:text"][0] for r in ent["/recorder/log"]]
    assert any(line.startswith("fk/fk1/safety/command: cannot decode SafetyCommand") for line in lines)
    assert any(line.startswith("fk/fk1/unknown/thing: no stream") for line in lines)
    assert len(ent["/images/front/labels"]) == 1  # the good ones after it still logged


def test_wrong_tensor_shape_is_counted_not_raised(tmp_path):
    seg = m.Segmentation(header=sample.header(sample.T0_NS, 1, "inference"), sensor="front")
    seg.labels.dtype, seg.labels.data = m.pb.DTYPE_UINT8, b"\x00" * 5
    seg.labels.shape.extend([2, 3])  # 6 bytes promised, 5 given
    logger, results, ent = run_logger(
        tmp_path / "r.rrd", [("fk/fk1/perception/front/segmentation", seg.SerializeToString())]
    )
    assert results == [False] and logger.counters["malformed:segmentation"] == 1
    assert "needs 6 bytes" in ent["/recorder/log"][0].values["TextLog:text"][0]


def test_gaps_in_publisher_sequence_are_counted_as_drops(tmp_path):
    msgs = []
    for seq in (1, 2, 5, 6, 9):
        vs = m.VehicleState(header=sample.header(sample.T0_NS + seq, seq, "vehicle_sim"), speed_mps=1.0)
        msgs.append(("fk/fk1/vehicle/state", vs.SerializeToString()))
    logger, _, _ = run_logger(tmp_path / "r.rrd", msgs)
    assert logger.counters["dropped:vehicle_state"] == 4


def test_staggered_scan_is_destaggered_with_the_pixel_shifts(tmp_path):
    rows, cols = 4, 8
    range_mm = np.arange(rows * cols, dtype=np.uint32).reshape(rows, cols) * 10 + 1000
    scan = m.LidarScan(
        header=sample.header(sample.T0_NS, 1, "ingest_front"), sensor="front", destaggered=False
    )
    scan.range_mm.dtype = m.pb.DTYPE_UINT32
    scan.range_mm.shape.extend([rows, cols])
    scan.range_mm.data = range_mm.tobytes()
    cfg = RecorderConfig(decimation={"every_nth": {"sim_truth": 1}})
    rec = rr.RecordingStream("t", recording_id="s")
    rec.save(str(tmp_path / "s.rrd"))
    logger = MessageLogger(rec, cfg)
    logger.shift_source = lambda sensor: np.array([0, 2, 4, 6])
    assert logger.handle("fk/fk1/lidar/front/scan", scan.SerializeToString())
    labels = (np.arange(rows * cols).reshape(rows, cols) % 10).astype(np.uint8)
    for seq, destaggered in ((1, False), (2, True)):  # the truth's own flag, not the last scan's
        gt = m.GroundTruth(header=sample.header(sample.T0_NS + seq, seq, "ingest_front"), sensor="front")
        gt.destaggered = destaggered
        gt.labels.CopyFrom(to_tensor(labels))
        assert logger.handle("fk/fk1/sim/truth/front", gt.SerializeToString())
    rec.flush()
    rec.disconnect()
    ent = snapshot.read(tmp_path / "s.rrd")
    got = snapshot.image(ent["/images/front/range"][0], "DepthImage")
    truth = [snapshot.image(r, "SegmentationImage") for r in ent["/images/front/truth"]]
    for r, shift in enumerate([0, 2, 4, 6]):
        np.testing.assert_array_equal(got[r], np.roll(range_mm[r], shift))
        np.testing.assert_array_equal(truth[0][r], np.roll(labels[r], shift))
    np.testing.assert_array_equal(truth[1], labels)


def test_reason_bits_are_named_from_the_dbc():
    names = reason_names()
    assert names[1024] == "PERSON_STOP"
    assert reason_text(1024 | 1, names) == "NO_INPUT|PERSON_STOP"
    assert reason_text(0, names) == "none"


def test_fields_are_drawn_behind_the_truck_when_it_reverses(tmp_path):
    vs = m.VehicleState(header=sample.header(sample.T0_NS, 1, "vehicle_sim"), speed_mps=0.8)
    vs.direction = m.Direction.DIRECTION_REVERSE
    cmd = sample.safety_command(sample.T0_NS + 1, 1, person_x_m=20.0, speed_mps=0.8)
    msgs = [
        ("fk/fk1/vehicle/state", vs.SerializeToString()),
        ("fk/fk1/safety/command", cmd.SerializeToString()),
    ]
    _, _, ent = run_logger(tmp_path / "r.rrd", msgs)
    slow = ent["/vehicle/fields/slow"][0].values["LineStrips3D:strips"][0]
    assert slow[:, 0].max() <= -0.6 + 1e-6  # truck.rear_x_m
    assert float(ent["/plots/speed/speed_mps"][0].values["Scalars:scalars"][0]) == pytest.approx(-0.8)


def test_latency_series_per_sensor_and_stage(tmp_path):
    _, _, ent = run_logger(tmp_path / "r.rrd", small_sequence(1))
    for sensor in ("front", "rear_down"):
        rows = ent[f"/plots/latency_ms/segmentation/{sensor}/inference"]
        assert float(rows[0].values["Scalars:scalars"][0]) == pytest.approx(8.0)  # sample: 8 ms a stage
        assert f"/plots/latency_ms/segmentation/{sensor}/end_to_end" in ent


def test_default_taps_are_the_recorded_streams_of_this_vehicle():
    from services.recorder.service import CONTROL_DEPTH, tap_keys

    keys = dict(tap_keys(RecorderConfig(vehicle="fk7")))
    assert keys == {s.wildcard("fk7"): (s.depth if s.shm else CONTROL_DEPTH) for s in topics.recorded()}
    assert "fk/fk7/lidar/*/frame" not in keys  # the table does not record frames
    given = tap_keys(RecorderConfig(keys=["fk/fk1/safety/**"], ring_depth=3))
    assert given == [("fk/fk1/safety/**", 3)]


def test_unstamped_message_stays_off_the_capture_timeline_and_is_counted(tmp_path):
    stamped = m.VehicleState(header=sample.header(sample.T0_NS, 1, "vehicle_sim"), speed_mps=1.0)
    unstamped = m.VehicleState(header=m.Header(seq=2, source="vehicle_sim"), speed_mps=2.0)
    msgs = [("fk/fk1/vehicle/state", x.SerializeToString()) for x in (stamped, unstamped)]
    logger, _, ent = run_logger(tmp_path / "r.rrd", msgs, decimation={"every_nth": {"vehicle_state": 1}})
    rows = ent["/plots/speed/speed_mps"]
    assert [(r.capture_ns, r.seq) for r in rows] == [(None, 2), (sample.T0_NS, 1)]
    assert logger.counters["no_stamp:vehicle_state"] == 1 and logger.counters["invalid:vehicle_state"] == 1


def test_the_simulator_pose_stream_is_logged_and_every_recorded_stream_has_a_handler(tmp_path):
    pose = m.VehicleState(header=sample.header(sample.T0_NS, 1, "vehicle"), x_m=3.0, y_m=-2.0, yaw_rad=0.5)
    key = topics.stream("sim_pose").format(vehicle="fk1")
    logger, results, ent = run_logger(tmp_path / "r.rrd", [(key, pose.SerializeToString())])
    assert results == [True] and logger.counters["received:sim_pose"] == 1
    assert float(ent["/plots/sim_pose/y_m"][0].values["Scalars:scalars"][0]) == pytest.approx(-2.0)
    assert "/plots/speed/speed_mps" not in ent  # the truck's speed is vehicle/state's, read off CAN
    assert {s.name for s in topics.recorded()} <= set(logger._handlers)


def run_tap_path(path, payloads, drop_keys=frozenset(), **cfg_fields):
    """As the service does it: the tap asks admit(key) before decoding; a payload in `drop_keys` at an
    odd position is lost on the way (a latest-wins ring or the network), after admit saw it or not."""
    cfg = RecorderConfig(mounts_file=sample_mounts(path.parent), **cfg_fields)
    rec = rr.RecordingStream("forksense_test", recording_id="dispatch_tap")
    rec.save(str(path))
    logger = MessageLogger(rec, cfg)
    logger.log_static()
    for i, (key, payload) in enumerate(payloads):
        if key in drop_keys and i % 2:
            continue  # never reached the recorder
        if logger.admit(key):
            logger.handle_decoded(key, decode(topics.match(key)[0].message, payload))
    rec.flush()
    rec.disconnect()
    return logger, snapshot.read(path)


def test_decimating_before_decode_logs_and_counts_as_decimating_after(tmp_path):
    payloads = small_sequence()
    after, _, ent_after = run_logger(tmp_path / "a.rrd", payloads)
    before, ent_before = run_tap_path(tmp_path / "b.rrd", payloads)
    assert {k: len(v) for k, v in ent_before.items()} == {k: len(v) for k, v in ent_after.items()}
    counted = ("received:", "decimated:", "logged:", "dropped:")
    assert {k: v for k, v in before.counters.items() if k.startswith(counted)} == {
        k: v for k, v in after.counters.items() if k.startswith(counted)
    }
    assert before.counters["decimated:scan"] > 0
    assert not any(k.startswith("dropped:") for k in before.counters)


def test_decimated_messages_are_not_counted_as_drops_but_lost_ones_are(tmp_path):
    seg_key = "fk/fk1/perception/front/segmentation"
    payloads = [(k, p) for k, p in small_sequence(8) if k == seg_key]  # seq 1..8 of one publisher
    logger, _ = run_tap_path(tmp_path / "r.rrd", payloads, decimation={"every_nth": {"segmentation": 3}})
    assert logger.counters["received:segmentation"] == 8
    assert logger.counters["decimated:segmentation"] == 5 and logger.counters["logged:segmentation"] == 3
    assert "dropped:segmentation" not in logger.counters
    lossy, _ = run_tap_path(
        tmp_path / "l.rrd", payloads, drop_keys={seg_key}, decimation={"every_nth": {"segmentation": 1}}
    )
    assert lossy.counters["logged:segmentation"] == 4 and lossy.counters["dropped:segmentation"] == 3


def test_while_shedding_large_streams_are_refused_and_counted_small_ones_still_logged(tmp_path):
    payloads = small_sequence(4)
    cfg = RecorderConfig(mounts_file=sample_mounts(tmp_path), decimation={"every_nth": {"segmentation": 1}})
    rec = rr.RecordingStream("forksense_test", recording_id="shed")
    rec.save(str(tmp_path / "r.rrd"))
    logger = MessageLogger(rec, cfg)
    logger.shedding = True
    admitted = [k for k, _ in payloads if logger.admit(k)]
    assert admitted and all(not topics.match(k)[0].shm for k in admitted)
    big = [k for k, _ in payloads if topics.match(k)[0].shm]
    assert sum(v for k, v in logger.counters.items() if k.startswith("shed:")) == len(big)
    assert logger.counters["shed:segmentation"] == 8 and "decimated:segmentation" not in logger.counters
    # one key's messages seq 1..4: logged, shed, shed, logged again -> the gap is shed, not dropped
    seg_key = "fk/fk1/perception/front/segmentation"
    segs = [(k, p) for k, p in small_sequence(4) if k == seg_key]
    logger.shedding = False
    for i, (key, payload) in enumerate(segs):
        logger.shedding = i in (1, 2)
        if logger.admit(key):
            logger.handle_decoded(key, decode(m.Segmentation, payload))
    assert [decode(m.Segmentation, p).header.seq for _, p in segs] == [1, 2, 3, 4]
    assert logger.counters["logged:segmentation"] == 2 and "dropped:segmentation" not in logger.counters
    rec.disconnect()


def test_a_service_that_stopped_is_a_note_not_an_error(tmp_path):
    cfg = RecorderConfig(mounts_file=sample_mounts(tmp_path))
    logger = MessageLogger(rr.RecordingStream("forksense_test", recording_id="health"), cfg)
    notes = []
    logger.note = lambda text, level="WARN": notes.append((level, text))
    logger._health(m.Health(service="inference", ok=False, status="stopped"), {})
    logger._health(m.Health(service="safety", ok=False, status="no model: x.onnx"), {})
    logger._health(m.Health(service="ingest_front", ok=True, status="running"), {})
    assert notes == [("INFO", "inference stopped"), ("ERROR", "safety unhealthy: no model: x.onnx")]
