"""The protobuf messages (generated from proto/forksense/v1/forksense.proto; never edit pb/ by hand) and
the header helpers every stage uses: `derive_header` (a child's header keeps its parent's capture stamp,
stage stamps and validity) and `stamp` (a stage's start/end on a header).
"""

from __future__ import annotations

import time

from forksense.contracts.pb.forksense.v1 import forksense_pb2 as pb

Header = pb.Header
StageStamp = pb.StageStamp
Tensor = pb.Tensor
LidarScan = pb.LidarScan
Frame = pb.Frame
Segmentation = pb.Segmentation
SafetyCommand = pb.SafetyCommand
VehicleState = pb.VehicleState
Health = pb.Health
StreamStats = pb.StreamStats
GroundTruth = pb.GroundTruth
SafetyState = pb.SafetyState
CounterKind = pb.CounterKind
Direction = pb.Direction


def now_ns() -> int:
    """Wall-clock nanoseconds, the time base of every stamp (hosts are PTP/NTP synchronised)."""
    return time.time_ns()


def derive_header(
    parent: pb.Header | None, frame_id: str, valid: bool = True, stamp_ns: int | None = None
) -> pb.Header:
    """A new header that keeps the parent's capture stamp and stage stamps; valid only if both are."""
    h = pb.Header(frame_id=frame_id, valid=valid)
    if parent is not None:
        h.stamp_ns = parent.stamp_ns
        h.stages.extend(parent.stages)
        h.valid = valid and parent.valid
    if stamp_ns is not None:
        h.stamp_ns = stamp_ns
    return h


def stamp(header: pb.Header, stage: str, start_ns: int, end_ns: int | None = None) -> None:
    """Append a stage's stamp; `end_ns` defaults to now."""
    header.stages.append(StageStamp(stage=stage, start_ns=start_ns, end_ns=end_ns or now_ns()))


__all__ = [
    "derive_header",
    "now_ns",
    "stamp",
    "pb",
    "Header",
    "StageStamp",
    "Tensor",
    "LidarScan",
    "Frame",
    "Segmentation",
    "SafetyCommand",
    "VehicleState",
    "Health",
    "StreamStats",
    "GroundTruth",
    "SafetyState",
    "CounterKind",
    "Direction",
]
