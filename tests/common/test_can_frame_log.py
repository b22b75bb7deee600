"""FrameLog: a log that cannot be written (disk full) counts the failures and never raises, because it
is called from the safety stage's cyclic sender and the CAN Notifier thread."""

from __future__ import annotations

import os

import can
import pytest

from node.can.log import FrameLog


@pytest.fixture
def full_disk_log(tmp_path):
    if not os.path.exists("/dev/full"):
        pytest.skip("/dev/full not available (a Linux device that fails every write with ENOSPC)")
    path = tmp_path / "can.log"
    path.symlink_to("/dev/full")
    return path


def test_a_full_disk_is_counted_not_raised(full_disk_log):
    flog = FrameLog(full_disk_log)
    msg = can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(8))
    for _ in range(1000):  # the writer's buffer fills after ~200 frames; every flush then fails
        flog.sent(msg, 1.0)
        flog.on_message_received(msg)
    flog.stop()
    assert flog.frames == 2000 and flog.errors > 0


def test_frames_are_written_in_candump_format(tmp_path):
    path = tmp_path / "can.log"
    flog = FrameLog(path)
    flog.sent(can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(range(8))), 12.5)
    flog.stop()
    assert flog.errors == 0 and "100#0001020304050607" in path.read_text()


def test_a_restarted_process_appends_to_the_log_it_wrote_before(tmp_path):
    path = tmp_path / "can.log"
    for can_id in (0x100, 0x101):  # the process before its crash, then the restarted one
        flog = FrameLog(path)
        flog.sent(can.Message(arbitration_id=can_id, is_extended_id=False, data=bytes(8)), 1.0)
        flog.stop()
    text = path.read_text()
    assert "100#0000000000000000" in text and "101#0000000000000000" in text
