"""Ouster recordings and live sensors as RawScans, all decoding through ouster-sdk 1.0.x.

- `open_recording(path)`: pcap (metadata JSON beside it, or given) or OSF (metadata inside), iterating
  `(sensor_index, OusterScan)` in file order; staggered images, as the sensor sends them.
- `open_live(...)`: a sensor streaming UDP to this host, metadata given (never reconfigures the sensor).
- `OsfWriter` / `write_pcap`: RawScans back to OSF (labels kept as custom fields) or real-format pcap.

No packet is parsed here by hand. Every failure to read a file is a `RecordingError` whose message is
one line naming the file. Imports ouster-sdk (not Zenoh, not protobuf).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt
from ouster.sdk import core, open_source, osf, pcap
from ouster.sdk import sensor as ouster_sensor

from forksense.lidar.scan import RawScan

LABEL_FIELD = "FORKSENSE_LABEL"  # uint8 class ids (forksense/contracts/classes.py), survives OSF only
INSTANCE_FIELD = "FORKSENSE_INSTANCE"  # uint16 instance ids
SENSOR_NAME_KEY = "forksense_sensor"  # in SensorInfo.user_data of what forksense records


class RecordingError(RuntimeError):
    """A recording (or its metadata) cannot be read; the message is one line naming the file."""


@dataclass
class OusterScan(RawScan):
    """A RawScan plus what only Ouster sources carry (column_status is RawScan's: bit 0 = column valid)."""

    complete: bool = True  # every column of the frame arrived


def _one_line(exc: BaseException) -> str:
    # ouster-sdk's SourceURLException spans lines ("Failed to create ... \nmore details: X"): keep X.
    text = str(exc).strip().splitlines() or [type(exc).__name__]
    return text[-1].removeprefix("more details: ").strip()


def parse_sensor_info(metadata_json: str, where: str | Path = "metadata") -> core.SensorInfo:
    """SensorInfo from a metadata JSON string; RecordingError naming `where` if it is not one."""
    try:
        return core.SensorInfo(metadata_json)
    except Exception as exc:  # the binding raises RuntimeError/ValueError variants
        raise RecordingError(f"{where}: not valid Ouster metadata ({_one_line(exc)})") from None


def xyz_from_range(info: core.SensorInfo, range_mm: np.ndarray) -> np.ndarray:
    """Sensor-frame points (H x W x 3, metres, staggered like range_mm) by ouster-sdk's XYZLut."""
    return core.XYZLut(info)(np.ascontiguousarray(range_mm, np.uint32))


def destagger(info: core.SensorInfo, image: np.ndarray, inverse: bool = False) -> np.ndarray:
    """ouster-sdk's own destagger of an image of this sensor (geometry.destagger where only the pixel
    shifts are known)."""
    return core.destagger(info, np.ascontiguousarray(image), inverse=inverse)


def pixel_shifts(metadata_json: str | bytes) -> np.ndarray | None:
    """The (H,) int64 pixel_shift_by_row of a metadata JSON as ouster-sdk reads it (any firmware's
    layout), or None if it is not valid Ouster metadata."""
    text = metadata_json.decode(errors="replace") if isinstance(metadata_json, bytes) else metadata_json
    try:
        info = parse_sensor_info(text)
    except RecordingError:
        return None
    return np.asarray(info.format.pixel_shift_by_row, dtype=np.int64)


# ---------------------------------------------------------------------------------------------------------
# LidarFrame <-> RawScan


def _first_valid_stamp(timestamps: np.ndarray, status: np.ndarray) -> int:
    valid = np.flatnonzero(status & 1)
    return int(timestamps[valid[0]]) if valid.size else int(timestamps[0])


def frame_to_scan(frame: core.LidarFrame, sensor: str) -> OusterScan:
    """Copy the first-return fields of a LidarFrame into an OusterScan (staggered)."""

    def field(name: str, dtype: npt.DTypeLike) -> np.ndarray | None:
        return np.array(frame.field(name), dtype) if frame.has_field(name) else None

    timestamps = np.array(frame.timestamp, np.uint64)
    status = np.array(frame.status, np.uint32)
    reflectivity = field(core.ChanField.REFLECTIVITY, np.uint8)
    if reflectivity is None:
        reflectivity = np.zeros((frame.h, frame.w), np.uint8)
    return OusterScan(
        sensor=sensor,
        frame_counter=int(frame.frame_id),
        stamp_ns=_first_valid_stamp(timestamps, status),
        reflectivity=reflectivity,
        column_timestamp_ns=timestamps,
        range_mm=field(core.ChanField.RANGE, np.uint32),
        signal=field(core.ChanField.SIGNAL, np.uint16),
        labels=field(LABEL_FIELD, np.uint8),
        instances=field(INSTANCE_FIELD, np.uint16),
        destaggered=False,
        column_status=status,
        complete=bool(frame.complete()),
    )


def scan_to_frame(
    scan: RawScan,
    info: core.SensorInfo,
    column_status: np.ndarray | None = None,
    with_signal: bool | None = None,
    with_labels: bool | None = None,
) -> core.LidarFrame:
    """A LidarFrame (staggered) holding the scan's range, reflectivity, signal, labels and instances.

    with_signal / with_labels: None keeps what the scan has; True writes the field (zeros where the
    scan has none: 0 = unlabeled); False leaves it out. Writers fix them so every frame of a stream
    has the same fields, which OSF requires.
    """
    if scan.range_mm is None:
        raise ValueError(
            f"scan of {scan.sensor} has no range_mm (a point source cannot become an Ouster frame)"
        )
    if scan.shape != (info.h, info.w):
        raise ValueError(f"scan {scan.shape} does not match the metadata's {info.h}x{info.w} image")
    with_signal = scan.signal is not None if with_signal is None else with_signal
    with_labels = scan.labels is not None if with_labels is None else with_labels

    def staggered(image: np.ndarray | None, dtype: npt.DTypeLike) -> np.ndarray:
        if image is None:
            return np.zeros((info.h, info.w), dtype)
        image = np.ascontiguousarray(image, dtype)
        return destagger(info, image, inverse=True) if scan.destaggered else image

    types = [
        core.FieldType(core.ChanField.RANGE, np.uint32),
        core.FieldType(core.ChanField.REFLECTIVITY, np.uint8),
    ]
    if with_signal:
        types.append(core.FieldType(core.ChanField.SIGNAL, np.uint16))
    frame = core.LidarFrame(info, types)
    frame.field(core.ChanField.RANGE)[:] = staggered(scan.range_mm, np.uint32)
    frame.field(core.ChanField.REFLECTIVITY)[:] = staggered(scan.reflectivity, np.uint8)
    if with_signal:
        frame.field(core.ChanField.SIGNAL)[:] = staggered(scan.signal, np.uint16)
    if with_labels:
        frame.add_field(LABEL_FIELD, staggered(scan.labels, np.uint8))
        frame.add_field(INSTANCE_FIELD, staggered(scan.instances, np.uint16))
    frame.timestamp[:] = scan.column_timestamp_ns
    status = column_status if column_status is not None else scan.column_status
    frame.status[:] = 1 if status is None else status
    frame.frame_id = int(scan.frame_counter)
    return frame


def with_sensor_name(metadata_json: str, sensor: str) -> str:
    """The metadata with our sensor id in its user_data (when that is free), so recordings keep it."""
    info = parse_sensor_info(metadata_json)
    if info.user_data and _forksense_name(info) is None:
        return metadata_json  # the integrator's own user_data wins; names then default to serials
    info.user_data = json.dumps({SENSOR_NAME_KEY: sensor})
    return info.to_json_string()


def _forksense_name(info: core.SensorInfo) -> str | None:
    try:
        doc = json.loads(info.user_data) if info.user_data else None
    except ValueError:
        return None
    return str(doc[SENSOR_NAME_KEY]) if isinstance(doc, dict) and SENSOR_NAME_KEY in doc else None


# ---------------------------------------------------------------------------------------------------------
# Recordings


def _sensor_name(info: core.SensorInfo, index: int, names: list[str] | None) -> str:
    """Given names, else the id forksense recorded in user_data, else the serial number."""
    if names is not None:
        return names[index]
    return _forksense_name(info) or (str(info.sn) if info.sn else f"sensor{index}")


class Recording:
    """An opened pcap or OSF file. Iterating yields (sensor_index, OusterScan) of complete frames.

    Incomplete frames (packets lost, file cut) are counted in `incomplete_frames`, not yielded. A file
    that yields no complete frame at all raises RecordingError at the end of the iteration.
    """

    def __init__(self, path: Path, source: core.FrameSetSource, sensor_names: list[str] | None) -> None:
        self.path = path
        self._source = source
        self.sensor_info: list[core.SensorInfo] = list(source.sensor_info)
        if sensor_names is not None and len(sensor_names) != len(self.sensor_info):
            raise RecordingError(
                f"{path}: {len(self.sensor_info)} sensors, but {len(sensor_names)} names given"
            )
        self.sensor_names = [_sensor_name(i, k, sensor_names) for k, i in enumerate(self.sensor_info)]
        self.metadata_json: list[str] = [i.to_json_string() for i in self.sensor_info]
        self.incomplete_frames = 0
        self.complete_frames = 0

    @property
    def kind(self) -> str:
        return self.path.suffix.lower().lstrip(".")

    def __iter__(self) -> Iterator[tuple[int, OusterScan]]:
        try:
            for frame_set in self._source:
                for index, frame in enumerate(frame_set):
                    if frame is None:
                        continue
                    scan = frame_to_scan(frame, self.sensor_names[index])
                    if not scan.complete:
                        self.incomplete_frames += 1
                        continue
                    self.complete_frames += 1
                    yield index, scan
        except RecordingError:
            raise
        except Exception as exc:  # the bindings raise plain RuntimeErrors on corrupt chunks
            raise RecordingError(f"{self.path}: unreadable ({_one_line(exc)})") from None
        if self.complete_frames == 0:
            raise RecordingError(
                f"{self.path}: no complete frame ({self.incomplete_frames} incomplete): {self._why()}"
            )

    def _why(self) -> str:
        """Why a recording gave no frame: an empty OSF, damaged OSF data, or (pcap) cut or other metadata."""
        if self.kind == "osf" and self.incomplete_frames == 0:
            try:
                chunks = len(list(osf.Reader(str(self.path)).chunks()))
            except Exception:  # the bindings raise plain RuntimeErrors on a damaged file
                chunks = -1
            if chunks == 0:
                return "an empty recording (no data in it)"
            return "its data cannot be read (damaged: a CRC error or a cut in the file)"
        return "truncated file, or metadata of another sensor or mode"

    def close(self) -> None:
        self._source.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def _find_json(path: Path) -> Path:
    for candidate in (path.with_suffix(".json"), path.with_name(path.stem + "_metadata.json")):
        if candidate.exists():
            return candidate
    raise RecordingError(
        f"{path}: no metadata JSON beside it ({path.with_suffix('.json').name}); give it with --meta"
    )


def open_recording(
    path: str | Path, meta: str | Path | list[str | Path] | None = None, sensor_names: list[str] | None = None
) -> Recording:
    """Open a .pcap (meta: JSON path(s); default the .json beside it) or an .osf (metadata inside)."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    kind = path.suffix.lower()
    if kind not in (".pcap", ".osf"):
        raise RecordingError(f"{path}: not a recording (expected .pcap or .osf)")
    kwargs: dict[str, Any] = {}
    if kind == ".pcap":
        metas = (
            [Path(m) for m in (meta if isinstance(meta, list) else [meta])] if meta else [_find_json(path)]
        )
        for m in metas:
            try:
                parse_sensor_info(m.read_text(), m)
            except OSError as exc:
                raise RecordingError(f"{m}: cannot read metadata ({exc.strerror})") from None
        kwargs["meta"] = [str(m) for m in metas]
    try:
        source = open_source(str(path), collate=True, **kwargs)
    except Exception as exc:
        raise RecordingError(f"{path}: cannot open ({_one_line(exc)})") from None
    _quiet_after_first_open()
    return Recording(path, source, sensor_names)


_sdk_warnings_shown = False


def _quiet_after_first_open() -> None:
    """ouster-sdk warns on every open of a legacy OSF ("contains out-of-order data"); a looped recording
    reopens it at each pass. The first open's warnings are shown, then the SDK logs errors only."""
    global _sdk_warnings_shown
    if not _sdk_warnings_shown:
        _sdk_warnings_shown = True
        core.init_logger("error")


def frame_period_ns(metadata_json: str) -> int:
    """One frame's duration by the metadata's mode (100 ms at 10 Hz, 50 ms at 20 Hz)."""
    fps = int(parse_sensor_info(metadata_json).format.fps) or 10
    return int(1e9 / fps)


# ---------------------------------------------------------------------------------------------------------
# Live sensors


class LiveSensor:
    """A sensor streaming to this host. `read()` returns the next complete scan, or None on timeout.

    The UDP socket stays open across timeouts, so reading again after a None recovers as soon as packets
    come back; incomplete frames are counted and skipped (never published half-filled).
    """

    def __init__(
        self, source: core.FrameSetSource, info: core.SensorInfo, sensor: str, timeout_s: float
    ) -> None:
        self._source = source
        self._iter = iter(source)
        self.info = info
        self.sensor = sensor
        self.timeout_s = timeout_s
        self.metadata_json = info.to_json_string()
        self.timeouts = 0
        self.incomplete_frames = 0

    def read(self) -> OusterScan | None:
        try:
            frame_set = next(self._iter)
        except ouster_sensor.ClientTimeout:
            self.timeouts += 1
            return None
        except StopIteration:
            raise RecordingError(f"live sensor {self.sensor}: source closed") from None
        frame = frame_set[0]
        if frame is None:
            return None
        scan = frame_to_scan(frame, self.sensor)
        if not scan.complete:
            self.incomplete_frames += 1
            return None
        return scan

    def close(self) -> None:
        self._source.close()


def open_live(
    host: str, lidar_port: int, imu_port: int, metadata_json: str, timeout_s: float, sensor: str = "lidar"
) -> LiveSensor:
    """Listen for a sensor's UDP packets on the given ports, using the given metadata.

    The sensor is neither reinitialised nor told where to send (do_not_reinitialize, no_auto_udp_dest):
    its configuration belongs to the vehicle integration, not to this process.
    """
    info = parse_sensor_info(metadata_json, f"metadata of live sensor {sensor}")
    info.config.udp_port_lidar = int(lidar_port)  # the SDK listens on the ports the metadata names
    info.config.udp_port_imu = int(imu_port)
    try:
        source = open_source(
            host,
            sensor_idx=0,  # a single sensor: no collation, which would wait for a frame set
            sensor_info=[info],
            do_not_reinitialize=True,
            no_auto_udp_dest=True,
            timeout=float(timeout_s),
        )
    except Exception as exc:
        raise RecordingError(f"live sensor {sensor} at {host}:{lidar_port}: {_one_line(exc)}") from None
    return LiveSensor(source, info, sensor, timeout_s)


# ---------------------------------------------------------------------------------------------------------
# Writers


class OsfWriter:
    """Write RawScans of one or more sensors to an OSF file (labels/instances as custom fields).

    OSF needs the same fields in every frame of a stream: `labels` True/False fixes whether label and
    instance fields are written (zeros for a scan without them), None takes it from each stream's first
    scan; signal likewise follows the first scan. `sensor_names` go into each sensor's user_data.
    """

    def __init__(
        self,
        path: str | Path,
        metadata_json_per_sensor: list[str],
        labels: bool | None = None,
        sensor_names: list[str] | None = None,
    ) -> None:
        self.path = Path(path)
        metas = list(metadata_json_per_sensor)
        if sensor_names is not None:
            metas = [with_sensor_name(m, n) for m, n in zip(metas, sensor_names, strict=True)]
        self.infos = [parse_sensor_info(m, f"{self.path} (metadata {k})") for k, m in enumerate(metas)]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = osf.Writer(str(self.path), self.infos)
        self._labels = labels
        self._fields: dict[int, tuple[bool, bool]] = {}  # sensor index -> (signal, labels)
        self.frames_written = 0

    def write(self, sensor_index: int, scan: RawScan) -> None:
        labels = scan.labels is not None if self._labels is None else self._labels
        signal, labels = self._fields.setdefault(sensor_index, (scan.signal is not None, labels))
        frame = scan_to_frame(scan, self.infos[sensor_index], with_signal=signal, with_labels=labels)
        self._writer.save(sensor_index, frame)
        self.frames_written += 1

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> OsfWriter:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def write_pcap(path: str | Path, metadata_json: str, scans: Iterable[RawScan]) -> int:
    """Write scans as the sensor's own UDP packets to a pcap, and the metadata beside it (.json).

    Labels do not survive (pcap holds only what the sensor sends). Returns the number of packets.
    """
    path = Path(path)
    info = parse_sensor_info(metadata_json, path.with_suffix(".json"))
    packet_format = core.PacketFormat(info)
    packets = []
    for scan in scans:
        packets.extend(core.frame_to_packets(scan_to_frame(scan, info), packet_format, info.init_id, info.sn))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.with_suffix(".json").write_text(metadata_json)
    port = info.config.udp_port_lidar or 7502
    return pcap.record(packets, str(path), lidar_port=port, imu_port=info.config.udp_port_imu or port + 1)


def metadata_summary(metadata_json: str) -> dict[str, Any]:
    """product, serial, columns, rows, fps, mode and profile of one sensor (inspect's 'sensors' entries)."""
    info = parse_sensor_info(metadata_json)
    return {
        "product": info.prod_line,
        "serial": str(info.sn),
        "columns": int(info.w),
        "rows": int(info.h),
        "fps": int(info.format.fps),
        "mode": str(info.config.lidar_mode),
        "profile": str(info.format.udp_profile_lidar).split(".")[-1],
        "firmware": str(info.fw_rev),
    }
