"""The protobuf messages (generated from proto/forksense/v1/forksense.proto; never edit pb/ by hand)."""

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
Direction = pb.Direction

__all__ = [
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
    "Direction",
]
