"""Scan sources: pacing by the data's own stamps, restamping, loop and end, and each source kind."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from forksense.lidar import kitti, ouster_io
from services.ingest import sources

REPO = Path(__file__).resolve().parents[2]


class FakeClock(sources.Clock):
    """Time moves only when the source sleeps (plus a fixed cost per reading of the clock: none)."""

    def __init__(self, start_ns: int = 5_000_000_000_000) -> None:
        self.t_ns = start_ns
        self.slept: list[float] = []
        super().__init__(self._sleep, lambda: self.t_ns)

    def _sleep(self, s: float) -> None:
        self.slept.append(s)
        self.t_ns += int(round(s * 1e9))


@pytest.mark.parametrize("rate, expected", [(1.0, [0.1, 0.1]), (2.0, [0.05, 0.05]), (0.0, [])])
def test_pacer_follows_stamps_at_rate(rate, expected):
    clock = FakeClock()
    pacer = sources.Pacer(clock, rate)
    for k in range(3):
        pacer.wait(10**18 + k * 100_000_000)
    assert clock.slept == pytest.approx(expected)


def test_pacer_restarts_when_far_behind():
    clock = FakeClock()
    pacer = sources.Pacer(clock, 1.0)
    pacer.wait(0)
    clock.t_ns += 5_000_000_000  # the consumer stalled for 5 s
    pacer.wait(100_000_000)
    pacer.wait(200_000_000)
    assert clock.slept == pytest.approx([0.1])  # no burst to catch up, then real time again


def _osf(tmp_path, so, n=3):
    meta = so.metadata(columns=512)
    path = tmp_path / "r.osf"
    with ouster_io.OsfWriter(path, [meta]) as w:
        for k in range(n):
            w.write(0, so.scan(meta, k))
    return path


def test_recording_source_paced_restamped_and_ends(tmp_path, synthetic_ouster):
    clock = FakeClock()
    cfg = sources.RecordingSource(path=str(_osf(tmp_path, synthetic_ouster)))
    src = sources.open_scan_source(cfg, "front", clock)
    got = [src.next_scan() for _ in range(3)]
    with pytest.raises(sources.EndOfSource):
        src.next_scan()
    assert clock.slept == pytest.approx([0.1, 0.1])
    assert [s.frame_counter for s in got] == [0, 1, 2] and {s.sensor for s in got} == {"front"}
    assert got[0].stamp_ns == 5_000_000_000_000 and got[2].stamp_ns == 5_000_200_000_000
    assert int(got[0].column_timestamp_ns[1] - got[0].column_timestamp_ns[0]) == 97_656
    assert src.metadata_json and json.loads(src.metadata_json)
    src.close()


def test_recording_source_loops_with_original_stamps(tmp_path, synthetic_ouster):
    cfg = sources.RecordingSource(
        path=str(_osf(tmp_path, synthetic_ouster, 2)), loop=True, restamp=False, rate=0
    )
    src = sources.open_scan_source(cfg, "front", FakeClock())
    stamps = [src.next_scan().stamp_ns for _ in range(5)]
    assert stamps == [10**18, 10**18 + 10**8] * 2 + [10**18]
    src.close()


def test_recording_source_bad_sensor_index(tmp_path, synthetic_ouster):
    cfg = sources.RecordingSource(path=str(_osf(tmp_path, synthetic_ouster, 1)), sensor_index=3)
    with pytest.raises(ouster_io.RecordingError, match="no sensor index 3"):
        sources.open_scan_source(cfg, "front", FakeClock())


def _kitti_sequence(root, frames: int) -> None:
    """KITTI sequence 2 of `frames` 4 x 8 scans: every point of frame i at (i+1, i+1, i+1) m, label 5."""
    xyz = np.ones((4, 8, 3), np.float32)
    meta = json.dumps({"lidar_data_format": {"pixels_per_column": 4, "columns_per_frame": 8}})
    kitti.write_sequence_meta(root, 2, "front", meta, np.eye(4), run=0, split="train")
    for i in range(frames):
        kitti.write_scan(root, 2, i, xyz * (i + 1), np.full((4, 8), 7, np.uint8), np.full((4, 8), 5))


def test_kitti_source(tmp_path):
    _kitti_sequence(tmp_path, 2)
    clock = FakeClock()
    src = sources.open_scan_source(sources.KittiSource(root=str(tmp_path), loop=True), "rear_down", clock)
    scans = [src.next_scan() for _ in range(3)]
    assert [float(s.xyz_m[0, 0, 0]) for s in scans] == [1.0, 2.0, 1.0]
    assert scans[0].destaggered and scans[0].range_mm is None and scans[0].labels[0, 0] == 5
    assert scans[1].stamp_ns - scans[0].stamp_ns == 100_000_000 and scans[0].sensor == "rear_down"
    assert json.loads(src.metadata_json)["lidar_data_format"]["columns_per_frame"] == 8


def test_sim_source_renders_at_the_given_pose_and_period():
    clock = FakeClock()
    poses = [None, (5.0, 1.0, 0.3)]
    cfg = sources.SimSource(columns=512, rows=32, seed=1)

    def pose():
        return poses.pop(0) if len(poses) > 1 else poses[0]

    src = sources.open_scan_source(cfg, "front", clock, pose=pose)
    a, b = src.next_scan(), src.next_scan()
    assert a.shape == (32, 512) and a.labels is not None and a.range_mm is not None
    assert b.stamp_ns - a.stamp_ns == 100_000_000 and a.stamp_ns == 5_000_000_000_000
    expected = src.sim.render("front", (5.0, 1.0, 0.3), 0.1)
    np.testing.assert_array_equal(b.range_mm, expected.range_mm)
    assert src.skipped == 0
    clock.t_ns += 350_000_000  # the consumer stalled: 2.5 periods late
    c = src.next_scan()
    assert src.skipped == 2 and c.stamp_ns - b.stamp_ns == 300_000_000  # skipped, not burst
    with pytest.raises(ValueError, match="no sensor 'left'"):
        sources.open_scan_source(cfg, "left", clock)


@pytest.mark.parametrize("phase_lock", [True, False])
def test_sim_sensors_started_apart_capture_together_when_phase_locked(phase_lock):
    cfg = sources.SimSource(columns=512, rows=32, seed=1, period_ms=400, phase_lock=phase_lock)
    clock = FakeClock()
    clock.t_ns += 37_000_000  # one process starts 37 ms into a 400 ms period ...
    front = sources.open_scan_source(cfg, "front", clock).next_scan()
    clock.t_ns += 158_000_000  # ... the other 158 ms later (the offsets a demo run showed)
    rear = sources.open_scan_source(cfg, "rear_down", clock).next_scan()
    if phase_lock:  # both on the 400 ms grid of the clock: the same capture stamp
        assert front.stamp_ns % 400_000_000 == 0 and rear.stamp_ns == front.stamp_ns + 400_000_000
    else:
        assert (rear.stamp_ns - front.stamp_ns) % 400_000_000 != 0


def test_sim_sensors_share_the_scenario_clock_when_given_an_epoch():
    clock = FakeClock()
    epoch = clock.t_ns - 2_000_000_000  # the run began 2 s ago; this ingest (re)started only now
    scenario = str(REPO / "deploy/scenarios/default.yaml")  # persons walk: the instant matters
    cfg = sources.SimSource(columns=512, rows=32, seed=1, scenario_path=scenario, epoch_ns=epoch)
    src = sources.open_scan_source(cfg, "front", clock)
    scan = src.next_scan()
    expected = src.sim.render("front", None, (scan.stamp_ns - epoch) / 1e9)
    np.testing.assert_array_equal(scan.range_mm, expected.range_mm)
    at_start = src.sim.render("front", None, 0.0)  # what the source rendered before it had an epoch
    assert np.count_nonzero(at_start.range_mm != scan.range_mm) > 100
    assert (scan.stamp_ns - epoch) / 1e9 == pytest.approx(2.0)


def test_kitti_source_skips_a_frame_that_broke_after_opening(tmp_path):
    # a truncated .bin raised out of next_scan (ingest exited; its restart met the same frame again)
    _kitti_sequence(tmp_path, 3)
    src = sources.open_scan_source(sources.KittiSource(root=str(tmp_path), loop=True), "front", FakeClock())
    bad = src.dataset.frames[1].bin_path
    bad.write_bytes(bad.read_bytes()[:-6])  # not a whole number of points any more
    scans = [src.next_scan() for _ in range(4)]
    assert scans[1] is None and src.skipped == 1
    assert [float(s.xyz_m[0, 0, 0]) for s in (scans[0], scans[2], scans[3])] == [1.0, 3.0, 1.0]


def test_pacer_keeps_its_rate_across_loop_points():
    """A looped two-frame recording at 10 Hz: one frame period at every step, the seam included."""
    clock = FakeClock()
    pacer = sources.Pacer(clock, 1.0)
    for _ in range(3):  # three passes
        pacer.wait(10**18)
        pacer.wait(10**18 + 100_000_000)
        pacer.loop(100_000_000)
    assert clock.slept == pytest.approx([0.1] * 5)


def test_one_frame_recording_loops_at_its_frame_rate(tmp_path, synthetic_ouster):
    cfg = sources.RecordingSource(path=str(_osf(tmp_path, synthetic_ouster, 1)), loop=True)
    clock = FakeClock()
    src = sources.open_scan_source(cfg, "front", clock)
    stamps = [src.next_scan().stamp_ns for _ in range(6)]
    assert np.diff(stamps).tolist() == [100_000_000] * 5  # 10 Hz, not flat out
    src.close()


def test_sdk_warnings_shown_for_the_first_open_only(shared_data):
    """ouster-sdk warns on every open of a legacy OSF; a looping source reopens it at every pass."""
    import subprocess
    import sys

    osf = str(shared_data / "pose_delta_1_128.osf")
    code = "from forksense.lidar import ouster_io\n"
    code += f"for _ in range(4): ouster_io.open_recording({osf!r}).close()\n"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert run.returncode == 0, run.stderr
    assert (run.stdout + run.stderr).count("Legacy OSF contains out-of-order data") == 1
