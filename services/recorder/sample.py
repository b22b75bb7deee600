"""A small synthetic yard as recorder input, for the tests, the benchmark and the snapshot demo.

Two OS0-128-like sensors (128 x 2048, 90 degree vertical field) see a ground plane with a lane marking,
a person walking towards the truck, a car, a tree and a ring of buildings, cast analytically with numpy.
`sequence()` yields (key, payload bytes) in capture order, exactly what the recorder receives off Zenoh.
Not a simulator: the real one lives with ingest; this only has to look right in a recording.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from forksense.contracts import messages as m
from forksense.contracts import topics
from forksense.contracts.classes import class_id
from forksense.contracts.codec import to_tensor

T0_NS = 1_765_000_000_000_000_000  # capture time of the first scan
ROWS, COLS = 128, 2048


def pose(x: float, y: float, z: float, pitch_rad: float = 0.0) -> np.ndarray:
    """Sensor-to-vehicle 4 x 4 pose: translation and a pitch (positive = nose down) about y."""
    c, s = np.cos(pitch_rad), np.sin(pitch_rad)
    p = np.eye(4)
    p[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    p[:3, 3] = [x, y, z]
    return p


EXTRINSICS = {"front": pose(1.0, 0.0, 2.2), "rear_down": pose(0.2, 0.0, 2.3, np.deg2rad(30))}


@dataclass
class Cast:
    xyz_m: np.ndarray  # H x W x 3, vehicle frame
    range_m: np.ndarray  # H x W, 0 = no return
    labels: np.ndarray  # H x W uint8
    reflectivity: np.ndarray  # H x W uint8
    normals: np.ndarray  # 3 x H x W


def rays(rows: int = ROWS, cols: int = COLS) -> np.ndarray:
    """Unit directions H x W x 3 in the sensor frame (azimuth decreasing with column, as Ouster)."""
    el = np.deg2rad(np.linspace(45.0, -45.0, rows))[:, None]
    az = np.deg2rad(np.linspace(180.0, -180.0, cols, endpoint=False))[None, :]
    return np.stack(np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)), -1)


def _cylinder(o: np.ndarray, d: np.ndarray, cx: float, cy: float, r: float, top: float) -> np.ndarray:
    """Distance along each ray to a vertical cylinder (inf where missed or above `top`)."""
    ox, oy, dx, dy = o[0] - cx, o[1] - cy, d[..., 0], d[..., 1]
    a = dx * dx + dy * dy + 1e-12
    b = 2 * (ox * dx + oy * dy)
    disc = b * b - 4 * a * (ox * ox + oy * oy - r * r)
    sq = np.sqrt(np.maximum(disc, 0))
    t = np.where((-b - sq) > 0, (-b - sq) / (2 * a), (-b + sq) / (2 * a))
    z = o[2] + t * d[..., 2]
    return np.where((disc > 0) & (t > 0) & (z >= 0) & (z <= top), t, np.inf)


def cast(sensor_pose: np.ndarray, person_x_m: float, rows: int = ROWS, cols: int = COLS) -> Cast:
    o = sensor_pose[:3, 3]
    d = rays(rows, cols) @ sensor_pose[:3, :3].T
    ground = np.where(d[..., 2] < -1e-6, -o[2] / np.minimum(d[..., 2], -1e-6), np.inf)
    hits = {
        "driveable_ground": ground,
        "person": _cylinder(o, d, person_x_m, 0.3, 0.3, 1.8),
        "car": _cylinder(o, d, 6.0, -4.5, 1.6, 1.5),
        "vegetation": _cylinder(o, d, -7.0, 7.0, 2.0, 5.0),
        "building": _inside_ring(o, d, 30.0, 8.0),
    }
    names = list(hits)
    stack = np.stack([hits[n] for n in names])
    nearest = stack.argmin(0)
    t = stack.min(0)
    valid = np.isfinite(t) & (t > 0.5) & (t < 60.0)
    xyz = o + d * np.where(valid, t, 0)[..., None]
    labels = np.array([class_id(n) for n in names], dtype=np.uint8)[nearest]
    on_ground = labels == class_id("driveable_ground")
    lane = on_ground & (np.abs(xyz[..., 1] - 2.0) < 0.08)
    labels = np.where(lane, class_id("lane_marking"), labels)
    labels = np.where(valid, labels, 0).astype(np.uint8)
    refl = np.where(lane, 200, np.where(on_ground, 20, 50))
    normals = _normals(xyz, labels)
    return Cast(
        xyz_m=np.where(valid[..., None], xyz, 0).astype(np.float32),
        range_m=np.where(valid, t, 0).astype(np.float32),
        labels=labels,
        reflectivity=np.where(valid, refl, 0).astype(np.uint8),
        normals=normals,
    )


def _inside_ring(o: np.ndarray, d: np.ndarray, r: float, top: float) -> np.ndarray:
    """Distance to the inside of a ring wall of radius r around the origin (the yard's buildings)."""
    ox, oy, dx, dy = o[0], o[1], d[..., 0], d[..., 1]
    a = dx * dx + dy * dy + 1e-12
    b = 2 * (ox * dx + oy * dy)
    t = (-b + np.sqrt(b * b - 4 * a * (ox * ox + oy * oy - r * r))) / (2 * a)
    z = o[2] + t * d[..., 2]
    return np.where((z >= 0) & (z <= top), t, np.inf)


def _normals(xyz: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Ground up, everything else radial in the xy plane (good enough for a normal map)."""
    radial = xyz.copy()
    radial[..., 2] = 0
    radial /= np.linalg.norm(radial, axis=-1, keepdims=True) + 1e-9
    ground = np.isin(labels, [class_id("driveable_ground"), class_id("lane_marking")])
    n = np.where(ground[..., None], [0.0, 0.0, 1.0], -radial)
    return np.moveaxis(np.where(labels[..., None] > 0, n, 0), -1, 0).astype(np.float32)


def header(stamp_ns: int, seq: int, source: str, stages: tuple[str, ...] = ()) -> m.Header:
    h = m.Header(stamp_ns=stamp_ns, publish_ns=stamp_ns + 5_000_000, seq=seq, source=source, valid=True)
    h.frame_id = "vehicle"
    for i, stage in enumerate(stages):  # 8 ms per stage, one after the other
        h.stages.add(
            stage=stage,
            start_ns=stamp_ns + (2 + 8 * i) * 1_000_000,
            end_ns=stamp_ns + (10 + 8 * i) * 1_000_000,
        )
    return h


def lidar_messages(sensor: str, c: Cast, stamp_ns: int, seq: int) -> list[tuple[str, m.Message]]:
    scan = m.LidarScan(header=header(stamp_ns, seq, f"ingest_{sensor}"), sensor=sensor, destaggered=True)
    to_tensor((c.range_m * 1000).astype(np.uint32), scan.range_mm)
    to_tensor(c.reflectivity, scan.reflectivity)
    frame = m.Frame(header=header(stamp_ns, seq, f"preprocess_{sensor}", ("preprocess",)), sensor=sensor)
    packed = np.concatenate(
        [c.range_m[None], c.reflectivity[None] / 255.0, np.moveaxis(c.xyz_m, -1, 0), c.normals]
    )
    to_tensor(packed.astype(np.float32), frame.input)
    frame.channels.extend(["range", "reflectivity", "x", "y", "z", "nx", "ny", "nz"])
    frame.mean.extend([0.0] * 8)
    frame.std.extend([1.0, 1 / 255.0] + [1.0] * 6)
    valid = c.labels > 0
    stages = ("preprocess", "inference")
    seg = m.Segmentation(header=header(stamp_ns, seq, "inference", stages), sensor=sensor, inference_ms=8.0)
    to_tensor(c.labels, seg.labels)
    to_tensor(c.xyz_m[valid], seg.points_xyz_m)
    to_tensor(c.labels[valid], seg.point_labels)
    truth = m.GroundTruth(header=header(stamp_ns, seq, f"ingest_{sensor}"), sensor=sensor, destaggered=True)
    to_tensor(c.labels, truth.labels)
    return [("scan", scan), ("frame", frame), ("segmentation", seg), ("sim_truth", truth)]


def safety_command(stamp_ns: int, seq: int, person_x_m: float, speed_mps: float) -> m.SafetyCommand:
    gap = person_x_m - 2.3
    state = (
        m.SafetyState.SAFETY_STATE_STOP
        if gap < 2.0
        else m.SafetyState.SAFETY_STATE_SLOW
        if gap < 5.0
        else m.SafetyState.SAFETY_STATE_DRIVE
    )
    cap = {m.SafetyState.SAFETY_STATE_STOP: 0.0, m.SafetyState.SAFETY_STATE_SLOW: 0.5}.get(state, 2.0)
    return m.SafetyCommand(
        header=header(stamp_ns, seq, "safety", ("preprocess", "inference", "safety")),
        state=state,
        speed_cap_mps=cap,
        nearest_obstacle_m=-1.0,
        nearest_person_m=gap,
        reason_bits=0 if state == m.SafetyState.SAFETY_STATE_DRIVE else (1024 if gap < 2.0 else 2048),
        perception_age_ms=40.0,
        stop_field_length_m=2.0,
        slow_field_length_m=5.0,
        field_width_m=1.6,
        steering_angle_rad=0.1,
        speed_mps=speed_mps,
    )


def sequence(
    frames: int = 5,
    vehicle: str = "fk1",
    sensors: tuple[str, ...] = ("front", "rear_down"),
    rows: int = ROWS,
    cols: int = COLS,
    safety_per_frame: int = 5,
) -> Iterator[tuple[str, bytes]]:
    """(key, payload) in capture order: per 100 ms scan period, lidar streams then 50 Hz safety/vehicle."""
    for i in range(frames):
        stamp = T0_NS + i * 100_000_000
        person_x = max(3.0, 11.0 - 1.6 * i)  # DRIVE, SLOW from the 4th scan, STOP from the 6th
        for sensor in sensors:
            c = cast(EXTRINSICS[sensor], person_x, rows, cols)
            for stream, msg in lidar_messages(sensor, c, stamp, i + 1):
                yield topics.stream(stream).format(vehicle=vehicle, sensor=sensor), msg.SerializeToString()
        for j in range(safety_per_frame):
            t = stamp + j * 20_000_000
            seq = i * safety_per_frame + j + 1
            cmd = safety_command(t, seq, person_x, 1.5)
            yield topics.stream("safety_command").format(vehicle=vehicle), cmd.SerializeToString()
            vs = m.VehicleState(header=header(t, seq, "vehicle_sim"), speed_mps=1.5, steering_angle_rad=0.1)
            vs.direction = m.Direction.DIRECTION_FORWARD
            yield topics.stream("vehicle_state").format(vehicle=vehicle), vs.SerializeToString()
