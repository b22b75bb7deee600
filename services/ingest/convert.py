"""RawScan <-> LidarScan / GroundTruth messages (docs/design.md, Messages), with checked shapes and dtypes.

Used by the ingest service (publish), `forksense record` (subscribe, write OSF) and `replay`. No Zenoh;
protobuf only through forksense/contracts/messages and codec. Bad payloads raise codec.PayloadError.
"""

from __future__ import annotations

import hashlib

import numpy as np

from forksense.contracts import codec
from forksense.contracts.messages import GroundTruth, Header, LidarScan
from forksense.lidar.scan import RawScan


def metadata_sha256(metadata_json: str) -> str:
    return hashlib.sha256(metadata_json.encode()).hexdigest()


def sensor_frame_id(sensor: str) -> str:
    return f"os_sensor/{sensor}"


def scan_to_message(scan: RawScan, metadata_sha: str, valid: bool = True) -> codec.Split:
    """A LidarScan with the scan's images in the payload tail; stamp = capture of the first column."""
    msg = LidarScan(
        header=Header(stamp_ns=int(scan.stamp_ns), frame_id=sensor_frame_id(scan.sensor), valid=valid),
        sensor=scan.sensor,
        metadata_sha256=metadata_sha,
        frame_counter=int(scan.frame_counter),
        destaggered=bool(scan.destaggered),
    )
    arrays = {
        "reflectivity": np.asarray(scan.reflectivity, np.uint8),
        "column_timestamp_ns": np.asarray(scan.column_timestamp_ns, np.uint64),
        "range_mm": None if scan.range_mm is None else np.asarray(scan.range_mm, np.uint32),
        "xyz_m": None if scan.xyz_m is None else np.asarray(scan.xyz_m, np.float32),
        "signal": None if scan.signal is None else np.asarray(scan.signal, np.uint16),
        "column_status": None if scan.column_status is None else np.asarray(scan.column_status, np.uint32),
    }
    return codec.split(msg, {k: v for k, v in arrays.items() if v is not None})


def _optional(t, dtype, shape) -> np.ndarray | None:
    return None if codec.is_empty(t) else codec.from_tensor(t, dtype, shape)


def message_to_scan(msg: LidarScan) -> RawScan:
    """The RawScan a LidarScan carries (arrays are read-only views of the message's bytes)."""
    refl = codec.from_tensor(msg.reflectivity, np.uint8, (None, None))
    h, w = refl.shape
    range_mm = _optional(msg.range_mm, np.uint32, (h, w))
    xyz = _optional(msg.xyz_m, np.float32, (h, w, 3))
    if range_mm is None and xyz is None:
        raise codec.PayloadError(f"LidarScan of {msg.sensor!r} has neither range_mm nor xyz_m")
    scan = RawScan(
        sensor=msg.sensor,
        frame_counter=int(msg.frame_counter),
        stamp_ns=int(msg.header.stamp_ns),
        reflectivity=refl,
        column_timestamp_ns=codec.from_tensor(msg.column_timestamp_ns, np.uint64, (w,)),
        range_mm=range_mm,
        xyz_m=xyz,
        signal=_optional(msg.signal, np.uint16, (h, w)),
        column_status=_optional(msg.column_status, np.uint32, (w,)),
        destaggered=bool(msg.destaggered),
    )
    return scan


def truth_message(scan: RawScan) -> codec.Split:
    """Ground truth of a labelled (simulated) scan, same stamp and layout as its LidarScan."""
    if scan.labels is None:
        raise ValueError(f"scan of {scan.sensor} has no labels")
    gt = GroundTruth(
        header=Header(stamp_ns=int(scan.stamp_ns), frame_id=sensor_frame_id(scan.sensor), valid=True),
        sensor=scan.sensor,
        destaggered=bool(scan.destaggered),  # laid out like the LidarScan it belongs to
    )
    arrays = {"labels": np.asarray(scan.labels, np.uint8)}
    if scan.instances is not None:
        arrays["instances"] = np.asarray(scan.instances, np.uint16)
    return codec.split(gt, arrays)


def truth_arrays(gt: GroundTruth, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray | None]:
    """(labels uint8, instances uint16 or None) of a GroundTruth, checked against the scan's shape."""
    return codec.from_tensor(gt.labels, np.uint8, shape), _optional(gt.instances, np.uint16, shape)
