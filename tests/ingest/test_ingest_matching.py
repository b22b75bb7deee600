"""TruthMatcher (each recorded scan written once, labelled when its truth came) and StampShift."""

from __future__ import annotations

import numpy as np

from forksense.lidar.scan import RawScan
from services.ingest.matching import StampShift, TruthMatcher


def scan(sensor, stamp, labels=None):
    return RawScan(
        sensor=sensor,
        frame_counter=stamp,
        stamp_ns=stamp,
        reflectivity=np.zeros((2, 3), np.uint8),
        column_timestamp_ns=np.arange(3, dtype=np.uint64) + stamp,
        range_mm=np.ones((2, 3), np.uint32),
        labels=labels,
    )


def truth(value):
    return np.full((2, 3), value, np.uint8), np.full((2, 3), value * 10, np.uint16)


def test_truth_after_scan_labels_it():
    m = TruthMatcher()
    assert m.scan(scan("front", 100)) == []
    (out,) = m.truth("front", 100, truth(3))
    assert out.stamp_ns == 100 and (out.labels == 3).all() and (out.instances == 30).all()
    assert (m.labelled, m.unlabelled) == (1, 0)


def test_scan_without_truth_released_by_next_scan_and_flush():
    m = TruthMatcher()
    m.scan(scan("front", 100))
    (out,) = m.scan(scan("front", 200))
    assert out.stamp_ns == 100 and out.labels is None
    (last,) = m.flush()
    assert last.stamp_ns == 200 and m.unlabelled == 2 and m.flush() == []


def test_truth_before_scan_and_sensors_independent():
    m = TruthMatcher()
    assert m.truth("rear_down", 100, truth(5)) == []
    assert m.scan(scan("front", 100)) == []  # front's truth has not come
    (out,) = m.scan(scan("rear_down", 100))
    assert out.sensor == "rear_down" and (out.labels == 5).all()
    assert m.truth("front", 999, truth(1)) == []  # truth of another stamp does not label it
    (front,) = m.flush()
    assert front.labels is None


def test_already_labelled_scan_passes_through():
    m = TruthMatcher()
    (out,) = m.scan(scan("front", 1, labels=np.ones((2, 3), np.uint8)))
    assert (out.labels == 1).all()


def test_stamp_shift_keeps_relative_timing_and_moves_forward_on_loop():
    shift = StampShift()
    a = shift(scan("front", 1_000), now_ns=50_000)
    b = shift(scan("rear_down", 1_040), now_ns=99_999)
    assert (a.stamp_ns, b.stamp_ns) == (50_000, 50_040)
    assert a.column_timestamp_ns.tolist() == [50_000, 50_001, 50_002]
    shift.restart()
    c = shift(scan("front", 1_000), now_ns=10)  # a clock that did not move still gives later stamps
    assert c.stamp_ns > b.stamp_ns
