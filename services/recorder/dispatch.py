"""Payload on a key -> decoded message -> arrays -> the rr_log functions. No Zenoh here.

`MessageLogger.handle(key, payload)` is the whole recorder minus the network: it finds the stream by
the key (forksense/contracts/topics.py), decodes it, applies per-stream decimation, puts the data on its own
capture time and logs it. An undecodable payload or an unknown key is counted and noted as a TextLog line
on recorder/log; it never raises.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Mapping

import numpy as np
import rerun as rr
from google.protobuf.message import Message

from forksense.contracts import messages as m
from forksense.contracts import topics
from forksense.contracts.codec import PayloadError, decode, from_tensor, is_empty
from forksense.lidar.geometry import destagger
from forksense.paths import DBC_PATH
from services.recorder import rr_log
from services.recorder.config import RecorderConfig
from services.recorder.decimate import Decimator


def reason_names() -> dict[int, str]:
    """Bit -> name of SafetyCommand.Reason, from the DBC (the only definition of the CAN frames)."""
    import cantools

    try:
        frame = cantools.database.load_file(str(DBC_PATH)).get_message_by_name("SafetyCommand")
        return {int(k): str(v) for k, v in frame.get_signal_by_name("Reason").choices.items()}
    except Exception:  # a missing or broken DBC only costs the names: bits are still shown
        return {}


def reason_text(bits: int, names: Mapping[int, str]) -> str:
    found = [names.get(1 << i, f"bit{i}") for i in range(32) if bits & (1 << i)]
    return "|".join(found) if found else "none"


def source(fields: Mapping[str, str]) -> str:
    """Whose message a key carries (its sensor or service): decimation counts per stream and source."""
    return fields.get("sensor", fields.get("service", ""))


def state_name(value: int) -> str:
    return m.SafetyState.Name(value).removeprefix("SAFETY_STATE_") if value in m.SafetyState.values() else "?"


class MessageLogger:
    """Logs the messages of any recorded stream to one rerun RecordingStream."""

    def __init__(
        self, rec: rr.RecordingStream, cfg: RecorderConfig, tick: Callable[[float], None] | None = None
    ):
        self.rec, self.cfg = rec, cfg
        self.decimator = Decimator(cfg.decimation.every_nth)
        self.counters: Counter[str] = Counter()
        self.pixel_shifts: dict[str, np.ndarray] = {}  # sensor -> pixel_shift_by_row, to destagger scans
        self.tick = tick or (lambda capture_s: None)
        # sensor -> pixel shifts, asked once per sensor on its first staggered scan (the service
        # queries the sensor metadata on Zenoh; tests set pixel_shifts directly)
        self.shift_source: Callable[[str], np.ndarray | None] = lambda sensor: None
        self._asked: set[str] = set()
        self._reasons = reason_names()
        self._last_state: int | None = None
        self._reversing = False
        self._drawn_fields: tuple | None = None  # what log_fields drew last (geometry and active field)
        self._drawn_markers: tuple | None = None  # what log_markers drew last (distances, path)
        self._last_seq: dict[tuple[str, str], int] = {}
        self._skipped: Counter[str] = Counter()  # per key: decimated by admit() since its last message
        self.shedding = False  # set by the service while rerun's writer is behind (sinks.Sinks.behind)
        self._handlers: dict[str, Callable[[Message, dict[str, str]], None]] = {
            "scan": self._scan,
            "frame": self._frame,
            "segmentation": self._segmentation,
            "safety_command": self._safety,
            "vehicle_state": self._vehicle,
            "sim_pose": self._pose,
            "health": self._health,
            "sim_truth": self._truth,
        }

    def log_static(self) -> None:
        """Class table and extrinsics; called again for every new file (sinks.Sinks.on_new_file)."""
        self._drawn_fields = None  # a new file gets the fields again with the next command
        poses = {s: np.asarray(p) for s, p in self.cfg.extrinsics.items()}
        t = self.cfg.truck
        outline = (t.rear_x_m, t.front_x_m, t.width_m)
        rr_log.log_static(self.rec, poses, self.cfg.model_dump_json(indent=2), outline)
        self._drawn_markers = None

    def note(self, text: str, level: str = "WARN") -> None:
        rr_log.log_event(self.rec, text, level)

    def handle(self, key: str, payload: bytes) -> bool:
        """Decode and log one payload; False (counted, noted) when it cannot be."""
        hit = topics.match(key)
        if hit is None:
            self._reject("unknown_key", key, "no stream in the table matches this key")
            return False
        stream, fields = hit
        try:
            msg = decode(stream.message, payload)
        except PayloadError as exc:
            self._reject(f"malformed:{stream.name}", key, str(exc))
            return False
        return self.handle_message(stream.name, fields, msg, key)

    def admit(self, key: str) -> bool:
        """The tap's filter, before a payload is copied or decoded: the decimation of the multi-MB (SHM)
        streams, whose every Nth message is all that is logged, and none of them while `shedding`.
        Small streams are always admitted (a safety state change is logged whatever the decimation, and
        needs the message to be seen)."""
        hit = topics.match(key)
        if hit is None or not hit[0].shm:
            return True
        stream, fields = hit
        self.counters[f"received:{stream.name}"] += 1
        if self.shedding:  # rerun cannot write what it has: nothing more of the large streams for now
            self.counters[f"shed:{stream.name}"] += 1
        elif self.decimator.take(stream.name, source(fields)):
            return True
        else:
            self.counters[f"decimated:{stream.name}"] += 1
        self._skipped[key] += 1
        return False

    def handle_decoded(self, key: str, msg: Message) -> bool:
        """Log one message the runtime's tap has decoded already (by the stream its key matches) and,
        for the streams admit() decimates, admitted already."""
        hit = topics.match(key)
        if hit is None:
            self._reject("unknown_key", key, "no stream in the table matches this key")
            return False
        return self.handle_message(hit[0].name, hit[1], msg, key, admitted=hit[0].shm)

    def reject_payload(self, key: str, payload: bytes, error: PayloadError) -> None:
        """A payload the tap could not decode: counted per stream and noted in the recording."""
        hit = topics.match(key)
        self._reject(f"malformed:{hit[0].name if hit else key}", key, str(error))

    def handle_message(
        self, stream: str, fields: dict[str, str], msg: Message, key: str = "", admitted: bool = False
    ) -> bool:
        """Count, decimate (unless admit() has: `admitted`) and log one decoded message."""
        self._count_gaps(stream, key or stream, msg.header)
        if not admitted:
            self.counters[f"received:{stream}"] += 1
            changed = stream == "safety_command" and msg.state != self._last_state
            if not changed and not self.decimator.take(stream, source(fields)):
                self.counters[f"decimated:{stream}"] += 1
                return True
        if not msg.header.valid:
            self.counters[f"invalid:{stream}"] += 1  # recorded all the same: that is worth seeing
        if msg.header.stamp_ns <= 0:
            self.counters[f"no_stamp:{stream}"] += 1
        rr_log.set_time(self.rec, msg.header.stamp_ns, msg.header.seq)
        if msg.header.stamp_ns > 0:
            self.tick(msg.header.stamp_ns * 1e-9)
        try:
            self._handlers[stream](msg, fields)
        except (PayloadError, ValueError) as exc:
            self._reject(f"malformed:{stream}", key or stream, str(exc))
            return False
        self.counters[f"logged:{stream}"] += 1
        return True

    def _reject(self, counter: str, key: str, why: str) -> None:
        self.counters[counter] += 1
        self.note(f"{key}: {why}")

    def _count_gaps(self, stream: str, key: str, header: m.Header) -> None:
        """Messages the ring channel (latest wins) or the network skipped, from the publisher's seq.
        Per key and source: one service may publish several keys, each with its own sequence. Those
        admit() left unread on purpose are decimated, not dropped."""
        last = self._last_seq.get((key, header.source))
        skipped = self._skipped.pop(key, 0)
        if last is not None and header.seq > last + 1 + skipped:
            self.counters[f"dropped:{stream}"] += header.seq - last - 1 - skipped
        self._last_seq[(key, header.source)] = header.seq

    def _image(self, img: np.ndarray, sensor: str, staggered: bool) -> np.ndarray:
        if staggered and sensor not in self.pixel_shifts and sensor not in self._asked:
            self._asked.add(sensor)
            found = self.shift_source(sensor)
            if found is not None:
                self.pixel_shifts[sensor] = found
            else:
                self.note(f"no pixel shifts for {sensor}: its staggered images are logged as they come")
        shifts = self.pixel_shifts.get(sensor)
        if staggered and shifts is not None:
            img = destagger(img, shifts)
        return rr_log.stride_image(img, self.cfg.decimation.image_columns_every_nth)

    # -- one handler per stream ------------------------------------------------------------------------
    def _scan(self, msg: m.LidarScan, fields: dict[str, str]) -> None:
        sensor = msg.sensor or fields["sensor"]
        staggered = not msg.destaggered
        if not is_empty(msg.range_mm):
            range_mm = from_tensor(msg.range_mm, np.uint32, (None, None))
        else:  # point sources (SemanticKITTI layout) carry xyz only
            range_mm = np.linalg.norm(from_tensor(msg.xyz_m, np.float32, (None, None, 3)), axis=-1) * 1000
        rr_log.log_range(self.rec, sensor, self._image(range_mm, sensor, staggered))
        if not is_empty(msg.reflectivity):
            refl = from_tensor(msg.reflectivity, np.uint8, (None, None))
            rr_log.log_reflectivity(self.rec, sensor, self._image(refl, sensor, staggered))

    def _frame(self, msg: m.Frame, fields: dict[str, str]) -> None:
        packed = from_tensor(msg.input, np.float32, (None, None, None))
        ch = rr_log.unnormalize_channels(packed, msg.channels, msg.mean, msg.std)
        if {"nx", "ny", "nz"} <= ch.keys():
            normals = np.stack([ch["nx"], ch["ny"], ch["nz"]])
            step = self.cfg.decimation.image_columns_every_nth
            rr_log.log_normals(self.rec, msg.sensor or fields["sensor"], normals[:, :, ::step])

    def _segmentation(self, msg: m.Segmentation, fields: dict[str, str]) -> None:
        sensor = msg.sensor or fields["sensor"]
        labels = from_tensor(msg.labels, np.uint8, (None, None))
        rr_log.log_label_image(self.rec, sensor, self._image(labels, sensor, staggered=False))
        if not is_empty(msg.points_xyz_m):
            xyz = from_tensor(msg.points_xyz_m, np.float32, (None, 3))
            ids = from_tensor(msg.point_labels, np.uint8, (len(xyz),))
            rr_log.log_points(self.rec, sensor, xyz, ids, self.cfg.decimation.points_every_nth)
        self._latency(f"segmentation/{sensor}", msg.header)
        rr_log.log_scalar(self.rec, f"plots/latency_ms/segmentation/{sensor}/inference_ms", msg.inference_ms)

    def _safety(self, msg: m.SafetyCommand, fields: dict[str, str]) -> None:
        state = state_name(msg.state)
        changed = msg.state != self._last_state
        self._last_state = msg.state
        reason = reason_text(msg.reason_bits, self._reasons) if changed else None
        rr_log.log_safety(
            self.rec,
            state,
            msg.speed_cap_mps,
            msg.nearest_obstacle_m,
            msg.nearest_person_m,
            msg.perception_age_ms,
            reason,
        )
        truck, reverse = self.cfg.truck, msg.speed_mps < 0 or self._reversing
        active = {"STOP": "stop", "SLOW": "slow"}.get(state)
        # drawn again only when what is drawn changes (to the mm and mrad): rerun shows the latest
        # polygons until then, and two LineStrips3D per command were the recorder's largest cost
        drawn = (
            *(round(float(v), 3) for v in (msg.stop_field_length_m, msg.slow_field_length_m)),
            *(round(float(v), 3) for v in (msg.field_width_m, msg.steering_angle_rad)),
            reverse,
            active,
        )
        if drawn != self._drawn_fields:
            start = truck.rear_x_m if reverse else truck.front_x_m
            fields_xy = {
                name: rr_log.field_polygon(
                    length, msg.field_width_m, msg.steering_angle_rad, start, truck.wheelbase_m, reverse
                )
                for name, length in (("stop", msg.stop_field_length_m), ("slow", msg.slow_field_length_m))
            }
            rr_log.log_fields(self.rec, fields_xy, active)
            self._drawn_fields = drawn
        self._markers(msg, reverse)
        self._latency("safety_command", msg.header)

    def _markers(self, msg: m.SafetyCommand, reverse: bool) -> None:
        """The nearest person / obstacle on the path, drawn again only when it moves by 0.1 m or more."""
        truck = self.cfg.truck
        distances = {"person": msg.nearest_person_m, "obstacle": msg.nearest_obstacle_m}
        drawn = (
            *(round(float(d), 1) for d in distances.values()),
            round(float(msg.steering_angle_rad), 2),
            reverse,
        )
        if drawn == self._drawn_markers:
            return
        start = truck.rear_x_m if reverse else truck.front_x_m
        where = {
            name: None
            if d < 0
            else rr_log.path_point(d, msg.steering_angle_rad, start, truck.wheelbase_m, reverse)
            for name, d in distances.items()  # negative: none in the message
        }
        rr_log.log_markers(self.rec, where, distances)
        self._drawn_markers = drawn

    def _vehicle(self, msg: m.VehicleState, fields: dict[str, str]) -> None:
        self._reversing = msg.direction == m.Direction.DIRECTION_REVERSE  # fields are drawn behind
        sign = -1.0 if self._reversing else 1.0
        rr_log.log_vehicle(self.rec, sign * msg.speed_mps, msg.steering_angle_rad)

    def _pose(self, msg: m.VehicleState, fields: dict[str, str]) -> None:
        rr_log.log_truck_pose(self.rec, msg.x_m, msg.y_m, msg.yaw_rad)

    def _health(self, msg: m.Health, fields: dict[str, str]) -> None:
        service = msg.service or fields.get("service", "?")
        rr_log.log_health(self.rec, service, msg.stage_p50_ms, msg.stage_p99_ms, msg.ok)
        if msg.status == "stopped":  # its final Health on a normal shutdown
            self.note(f"{service} stopped", "INFO")
        elif not msg.ok:
            self.note(f"{service} unhealthy: {msg.status}", "ERROR")

    def _truth(self, msg: m.GroundTruth, fields: dict[str, str]) -> None:
        sensor = msg.sensor or fields["sensor"]
        labels = from_tensor(msg.labels, np.uint8, (None, None))
        rr_log.log_label_image(
            self.rec, sensor, self._image(labels, sensor, not msg.destaggered), name="truth"
        )

    def _latency(self, stream: str, header: m.Header) -> None:
        stages = [(s.stage, s.start_ns, s.end_ns) for s in header.stages]
        rr_log.log_latency(self.rec, stream, rr_log.stage_latencies_ms(header.stamp_ns, stages))
