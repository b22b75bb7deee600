"""One small rerun logging function per stream: numpy in, rerun calls out (no Zenoh, no protobuf).

Entity tree (the blueprint in blueprint.py shows it):
  /                                   AnnotationContext of the class table (static, once)
  vehicle                             ISO 8855 vehicle frame (x forward, y left, z up), static
  vehicle/sensors/<sensor>            sensor extrinsics, Transform3D (static)
  vehicle/truck                       the truck's outline (Boxes3D, static)
  vehicle/points/<sensor>             labelled points (class ids) but the ground, sized by range
  vehicle/ground/<sensor>             the ground classes' points, small and in dimmed colours
  vehicle/fields/{stop,slow}          safety fields, thick LineStrips3D above the ground, one height each
  vehicle/markers/{person,obstacle}   the safety stage's nearest person / obstacle on the path, labelled
  images/<sensor>/{labels,truth,range,reflectivity,normals}
  safety/log, recorder/log            TextLog
  plots/...                           Scalars time series (speed, speed cap, latency per stage, ...)

Time always comes from the message: a "capture" timeline (header.stamp_ns) and a "seq" sequence
timeline (header.seq). rerun also stamps its own log_time; nothing in the layout uses it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
import rerun as rr

from forksense.contracts.classes import CLASSES, SafetyRole, ids_with_role

STATE_COLORS = {"DRIVE": (0, 200, 0), "SLOW": (255, 200, 0), "STOP": (255, 0, 0), "FAULT": (255, 0, 255)}
# crimson and yellow: apart from every class colour (a person is red, a forklift orange), so that a
# field never reads as points of a class, on screen or in bench/check_viewer.py's pixel count
FIELD_COLORS = {"stop": (235, 20, 110), "slow": (255, 225, 0)}
# Each field at a height of its own above the ground points (z = 0): where the stop and slow outlines
# share an edge (the truck's face, the sides) they no longer z-fight, and the stop field is drawn on top.
FIELD_HEIGHT_M = {"stop": 0.30, "slow": 0.15}
FIELD_RADIUS_M = {"idle": 0.06, "active": 0.12}  # thick enough to see from the default camera
MARKER_COLORS = {"person": (255, 90, 200), "obstacle": (255, 255, 255)}  # apart from the classes too
MARKER_HEIGHT_M = 1.2
GROUND_IDS = np.zeros(256, dtype=bool)  # class id -> drawn as ground (small, dimmed)
GROUND_IDS[ids_with_role(SafetyRole.FREE, SafetyRole.NOT_DRIVEABLE, SafetyRole.IGNORED)] = True
GROUND_DIM = 0.45  # ground colours at this share of their brightness: the rest stands out
# point radius = POINT_RADIUS_M + POINT_RADIUS_PER_M * horizontal range: far points stay visible
POINT_RADIUS_M, POINT_RADIUS_PER_M, GROUND_RADIUS_M = 0.03, 0.005, 0.03
TIMELINE = "capture"
SEQ_TIMELINE = "seq"


def class_annotation(dim: float = 1.0) -> rr.AnnotationContext:
    """The AnnotationContext of the class table (forksense/contracts/classes.py), the only class list;
    `dim` < 1 darkens the colours (the ground's subtree)."""
    return rr.AnnotationContext(
        [
            rr.AnnotationInfo(id=c.id, label=c.name, color=tuple(int(v * dim) for v in c.color))
            for c in CLASSES
        ]
    )


def log_static(
    rec: rr.RecordingStream,
    extrinsics: Mapping[str, np.ndarray],
    config_json: str | None = None,
    truck: tuple[float, float, float] | None = None,
) -> None:
    """Class table, vehicle frame axes, sensor mounting poses, the truck's outline (rear x, front x,
    width) and the effective recorder config: logged once per file, static."""
    rec.log("/", class_annotation(), static=True)
    rec.log("vehicle/ground", class_annotation(GROUND_DIM), static=True)
    if config_json is not None:
        rec.log("recorder/config", rr.TextDocument(config_json, media_type="text/plain"), static=True)
    rec.log("vehicle", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if truck is not None:
        rear, front, width = truck
        box = rr.Boxes3D(
            centers=[[(rear + front) / 2, 0.0, 1.0]],
            half_sizes=[[(front - rear) / 2, width / 2, 1.0]],
            colors=[(170, 170, 170)],
            radii=0.02,
        )
        rec.log("vehicle/truck", box, static=True)
    for sensor, pose in extrinsics.items():
        log_extrinsics(rec, sensor, pose)


def log_extrinsics(rec: rr.RecordingStream, sensor: str, pose: np.ndarray) -> None:
    """Sensor-to-vehicle 4 x 4 pose as a static Transform3D, plus a marker at the sensor origin."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4):
        raise ValueError(f"extrinsics of {sensor!r} must be 4 x 4, got {pose.shape}")
    path = f"vehicle/sensors/{sensor}"
    rec.log(path, rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]), static=True)
    origin = rr.Points3D([[0.0, 0.0, 0.0]], radii=0.08, colors=[(230, 230, 230)], labels=[sensor])
    rec.log(f"{path}/origin", origin, static=True)


def set_time(rec: rr.RecordingStream, stamp_ns: int, seq: int) -> None:
    """Put the following calls on the data's own time: capture stamp (s since epoch) and sequence."""
    if stamp_ns <= 0:  # a producer that never stamped: keep it off the capture timeline, not at 1970
        rec.disable_timeline(TIMELINE)
    else:  # datetime64[ns] keeps the stamp exact (a float of seconds loses ~256 ns at today's epoch)
        rec.set_time(TIMELINE, timestamp=np.datetime64(int(stamp_ns), "ns"))
    rec.set_time(SEQ_TIMELINE, sequence=int(seq))


def decimate_points(xyz_m: np.ndarray, labels: np.ndarray, every_nth: int) -> tuple[np.ndarray, np.ndarray]:
    """Every Nth point (a plain stride keeps the scan pattern and costs nothing)."""
    if xyz_m.ndim != 2 or xyz_m.shape[1] != 3 or len(labels) != len(xyz_m):
        raise ValueError(f"points must be N x 3 with N labels, got {xyz_m.shape} and {labels.shape}")
    step = max(1, int(every_nth))
    return xyz_m[::step], labels[::step]


def log_points(
    rec: rr.RecordingStream, sensor: str, xyz_m: np.ndarray, labels: np.ndarray, every_nth: int = 1
) -> int:
    """Labelled points in the vehicle frame, coloured by the AnnotationContext: the ground classes on
    vehicle/ground/<sensor> (small, dimmed: one radius for all), the rest on vehicle/points/<sensor>
    with radii growing with range (a far person is as visible as a near one). Returns points logged."""
    xyz, ids = decimate_points(np.asarray(xyz_m), np.asarray(labels), every_nth)
    xyz = xyz.astype(np.float32, copy=False)
    ground = GROUND_IDS[ids.astype(np.uint8, copy=False)]
    rest = ~ground
    above = xyz[rest]
    radii = POINT_RADIUS_M + POINT_RADIUS_PER_M * np.hypot(above[:, 0], above[:, 1])
    rec.log(
        f"vehicle/points/{sensor}",
        rr.Points3D(above, class_ids=ids[rest].astype(np.uint16), radii=radii.astype(np.float32)),
    )
    rec.log(
        f"vehicle/ground/{sensor}",
        rr.Points3D(xyz[ground], class_ids=ids[ground].astype(np.uint16), radii=GROUND_RADIUS_M),
    )
    return len(xyz)


def stride_image(image: np.ndarray, every_nth: int) -> np.ndarray:
    """Spatial decimation of an image: every Nth column (rows are few: 128 beams)."""
    step = max(1, int(every_nth))
    return image[:, ::step] if step > 1 else image


def log_label_image(rec: rr.RecordingStream, sensor: str, labels: np.ndarray, name: str = "labels") -> None:
    """H x W class ids (prediction `labels`, or ground truth `truth`) as a SegmentationImage."""
    rec.log(f"images/{sensor}/{name}", rr.SegmentationImage(np.asarray(labels, dtype=np.uint8)))


def log_range(rec: rr.RecordingStream, sensor: str, range_mm: np.ndarray) -> None:
    """H x W range in mm (0 = no return) as a uint32 DepthImage, exact as the sensor sent it.

    Not float32 metres (40 % more logging CPU) and not uint16 steps: genuine OS0 scans carry returns
    beyond 200 m, which 16 bits of 2 mm would clip."""
    mm = np.asarray(range_mm)
    mm = mm if mm.dtype == np.uint32 else np.rint(mm).astype(np.uint32)
    rec.log(f"images/{sensor}/range", rr.DepthImage(mm, meter=1000.0, colormap="turbo"))


def log_reflectivity(rec: rr.RecordingStream, sensor: str, reflectivity: np.ndarray) -> None:
    """H x W calibrated reflectivity (uint8) as a greyscale Image."""
    refl = np.clip(np.asarray(reflectivity), 0, 255).astype(np.uint8)
    rec.log(f"images/{sensor}/reflectivity", rr.Image(refl, color_model="L"))


def normals_to_rgb(normals: np.ndarray) -> np.ndarray:
    """3 x H x W unit normals to H x W x 3 uint8 colours ((n + 1) / 2, the usual normal map)."""
    n = np.nan_to_num(np.asarray(normals, dtype=np.float32))
    if n.ndim != 3 or n.shape[0] != 3:
        raise ValueError(f"normals must be 3 x H x W, got {n.shape}")
    return np.clip((np.moveaxis(n, 0, -1) + 1.0) * 127.5, 0, 255).astype(np.uint8)


def log_normals(rec: rr.RecordingStream, sensor: str, normals: np.ndarray) -> None:
    rec.log(f"images/{sensor}/normals", rr.Image(normals_to_rgb(normals), color_model="RGB"))


def field_polygon(
    length_m: float,
    width_m: float,
    steering_angle_rad: float,
    start_x_m: float,
    wheelbase_m: float,
    reverse: bool = False,
    samples: int = 16,
) -> np.ndarray:
    """Closed outline (N x 3, z = 0) of a field swept along the arc the steering angle predicts.

    Display geometry only (the safety stage owns the real fields): curvature tan(delta) / wheelbase,
    positive = turning left, starting at the truck's face `start_x_m` and mirrored behind when reversing.
    """
    if length_m <= 0 or width_m <= 0:
        return np.zeros((0, 3), dtype=np.float32)
    k = float(np.tan(steering_angle_rad)) / float(wheelbase_m)
    s = np.linspace(0.0, float(length_m), samples)
    if abs(k) < 1e-6:
        cx, cy, heading = s, np.zeros_like(s), np.zeros_like(s)
    else:
        cx, cy, heading = np.sin(k * s) / k, (1.0 - np.cos(k * s)) / k, k * s
    nx, ny = -np.sin(heading), np.cos(heading)
    half = width_m / 2.0
    left = np.stack([cx + half * nx, cy + half * ny], axis=1)
    right = np.stack([cx - half * nx, cy - half * ny], axis=1)
    outline = np.concatenate([left, right[::-1], left[:1]])
    outline[:, 0] = start_x_m - outline[:, 0] if reverse else start_x_m + outline[:, 0]
    return np.column_stack([outline, np.zeros(len(outline))]).astype(np.float32)


def log_fields(rec: rr.RecordingStream, fields: Mapping[str, np.ndarray], active: str | None = None) -> None:
    """Field polygons (name -> N x 3, vehicle frame), each lifted to its own height above the ground
    and in one colour; the active one (the one that fired) drawn thicker."""
    for name, poly in fields.items():
        color = FIELD_COLORS.get(name, (200, 200, 200))
        radius = FIELD_RADIUS_M["active" if name == active else "idle"]
        strips = []
        if len(poly):
            lifted = np.array(poly, dtype=np.float32)
            lifted[:, 2] = FIELD_HEIGHT_M.get(name, 0.1)
            strips = [lifted]
        rec.log(f"vehicle/fields/{name}", rr.LineStrips3D(strips, colors=[color], radii=radius))


def path_point(
    distance_m: float, steering_angle_rad: float, start_x_m: float, wheelbase_m: float, reverse: bool = False
) -> np.ndarray:
    """The point `distance_m` along the arc the steering angle predicts, from the truck's face (the
    centre line of field_polygon), at MARKER_HEIGHT_M."""
    k = float(np.tan(steering_angle_rad)) / float(wheelbase_m)
    s = float(distance_m)
    x, y = (s, 0.0) if abs(k) < 1e-6 else (np.sin(k * s) / k, (1.0 - np.cos(k * s)) / k)
    return np.array([start_x_m - x if reverse else start_x_m + x, y, MARKER_HEIGHT_M], dtype=np.float32)


def log_markers(
    rec: rr.RecordingStream, markers: Mapping[str, np.ndarray | None], distances: Mapping[str, float]
) -> None:
    """The nearest person / obstacle the safety stage reports, as a labelled marker on the predicted
    path at its distance ("person 3.4 m"); None clears the marker (none in the message)."""
    for name, where in markers.items():
        path = f"vehicle/markers/{name}"
        if where is None:
            rec.log(path, rr.Clear(recursive=False))
            continue
        label = f"{name} {distances[name]:.1f} m"
        color = MARKER_COLORS.get(name, (255, 255, 255))
        rec.log(path, rr.Points3D([where], radii=0.25, colors=[color], labels=[label], show_labels=True))


def log_safety(
    rec: rr.RecordingStream,
    state: str,
    speed_cap_mps: float,
    nearest_obstacle_m: float,
    nearest_person_m: float,
    perception_age_ms: float,
    reason: str | None = None,
) -> None:
    """Safety command as time series; `reason` given (a state change) also writes a TextLog line."""
    rec.log("plots/speed/speed_cap_mps", rr.Scalars(float(speed_cap_mps)))
    rec.log("plots/safety/state", rr.Scalars(state_value(state)))
    if reason is not None and state in STATE_COLORS:  # a change: the series takes the state's colour
        rec.log("plots/safety/state", rr.SeriesLines(colors=[STATE_COLORS[state]], widths=3.0))
    rec.log("plots/perception_age_ms", rr.Scalars(float(perception_age_ms)))
    for name, value in (("nearest_obstacle_m", nearest_obstacle_m), ("nearest_person_m", nearest_person_m)):
        if value >= 0:  # negative = none in the message
            rec.log(f"plots/distance/{name}", rr.Scalars(float(value)))
    if reason is not None:
        level = "INFO" if state == "DRIVE" else "WARN" if state == "SLOW" else "ERROR"
        rec.log("safety/log", rr.TextLog(f"{state}: {reason}", level=level, color=STATE_COLORS.get(state)))


def state_value(state: str) -> float:
    """DRIVE 0, SLOW 1, STOP 2, FAULT 3 (the state timeline's axis), -1 for an unknown state."""
    return float(list(STATE_COLORS).index(state)) if state in STATE_COLORS else -1.0


def log_vehicle(rec: rr.RecordingStream, speed_mps: float, steering_angle_rad: float) -> None:
    rec.log("plots/speed/speed_mps", rr.Scalars(float(speed_mps)))
    rec.log("plots/steering_angle_rad", rr.Scalars(float(steering_angle_rad)))


def log_truck_pose(rec: rr.RecordingStream, x_m: float, y_m: float, yaw_rad: float) -> None:
    """The simulator's truck pose in the yard (plots only: the 3D view stays in the vehicle frame)."""
    rec.log("plots/sim_pose/x_m", rr.Scalars(float(x_m)))
    rec.log("plots/sim_pose/y_m", rr.Scalars(float(y_m)))
    rec.log("plots/sim_pose/yaw_rad", rr.Scalars(float(yaw_rad)))


def stage_latencies_ms(stamp_ns: int, stages: Iterable[tuple[str, int, int]]) -> dict[str, float]:
    """Per-stage processing time, and capture-to-end of the last stage as `end_to_end`."""
    out: dict[str, float] = {}
    last_end = None
    for name, start_ns, end_ns in stages:
        out[name] = (end_ns - start_ns) * 1e-6
        last_end = end_ns
    if last_end is not None and stamp_ns > 0:
        out["end_to_end"] = (last_end - stamp_ns) * 1e-6
    return out


def log_latency(rec: rr.RecordingStream, stream: str, latencies_ms: Mapping[str, float]) -> None:
    for stage, value in latencies_ms.items():
        rec.log(f"plots/latency_ms/{stream}/{stage}", rr.Scalars(float(value)))


def log_health(
    rec: rr.RecordingStream, service: str, stage_p50_ms: float, stage_p99_ms: float, ok: bool
) -> None:
    rec.log(f"plots/health/{service}/stage_p50_ms", rr.Scalars(float(stage_p50_ms)))
    rec.log(f"plots/health/{service}/stage_p99_ms", rr.Scalars(float(stage_p99_ms)))
    rec.log(f"plots/health/{service}/ok", rr.Scalars(1.0 if ok else 0.0))


def log_scalar(rec: rr.RecordingStream, path: str, value: float) -> None:
    rec.log(path, rr.Scalars(float(value)))


def log_event(rec: rr.RecordingStream, text: str, level: str = "WARN") -> None:
    """The recorder's own notes (undecodable payloads, sink errors) on recorder/log."""
    rec.log("recorder/log", rr.TextLog(text, level=level))


def unnormalize_channels(
    packed: np.ndarray, channels: Iterable[str], mean: Iterable[float], std: Iterable[float]
) -> dict[str, np.ndarray]:
    """C x H x W model input back to named physical channels: value * std + mean."""
    names = list(channels)
    mean_a = np.asarray(list(mean) or [0.0] * len(names), dtype=np.float32)
    std_a = np.asarray(list(std) or [1.0] * len(names), dtype=np.float32)
    if packed.ndim != 3 or not (packed.shape[0] == len(names) == len(mean_a) == len(std_a)):
        raise ValueError(f"input {packed.shape} does not match {len(names)} channels / mean / std")
    return {n: packed[i] * std_a[i] + mean_a[i] for i, n in enumerate(names)}
