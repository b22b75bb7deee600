"""Label-free checks of a model on real, unlabelled Ouster recordings (`forksense evaluate --real`).

No labels exist for real scans, so what is checked is what any correct labelling must satisfy once the
scan is levelled (ground at z = 0, normal +z):

- `near_ground_ground`: share of returns within `ground_band_m` of the ground plane (and within
  `max_distance_m` horizontally, where a plane is still a good model of the terrain) labelled as a
  ground class (driveable_ground, other_ground, lane_marking);
- `above_non_ground`: share of returns 0.5-3 m above the plane labelled as a non-ground class;
- `person`: share of all returns labelled person (these recordings hold no person: every one is false);
- `flicker`: between consecutive frames of one sensor, share of pixels with a return in both whose
  label changed (none where a sensor has a single frame).

Levelling: each sensor's own ground plane, fitted on its first frame in the sensor frame (RANSAC over
point triples, then least squares on the inliers, normal oriented towards the sensor; planes through
the sensor are not ground), gives the extrinsics (rotation of the normal onto +z, height above the
plane) with which the scan is preprocessed exactly as the preprocess service would. Yaw stays as the
sensor has it (it cannot be seen from the ground). Recordings: every .osf and .pcap (with its .json)
in a folder.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from forksense.contracts.classes import BY_NAME
from forksense.lidar.calibration import CalibrationError, GroundFit, fit_ground, mount_from_ground
from forksense.lidar.preprocessing import Preprocessed, pack, preprocess_ranges
from models.data import normals_settings

GROUND = tuple(BY_NAME[n].id for n in ("driveable_ground", "other_ground", "lane_marking"))
PERSON = BY_NAME["person"].id


class RealCheckError(ValueError):
    """A recording that cannot be checked (one line naming the file)."""


def fit_plane(points: np.ndarray) -> GroundFit:
    """The ground plane of one sensor's returns (forksense.lidar.calibration, the fit `forksense
    calibrate` uses); RealCheckError where there is none."""
    try:
        return fit_ground(points, min_height_m=0.3)
    except CalibrationError as exc:
        raise RealCheckError(str(exc)) from None


def levelling(fit: GroundFit) -> np.ndarray:
    """4x4 sensor -> levelled frame: the ground of `fit` at z = 0, the sensor at its height above it."""
    return mount_from_ground(fit).transform()


@dataclass
class Checks:
    """Counts over the frames of one recording; `result()` gives the shares in percent."""

    ground_band_m: float = 0.2
    max_distance_m: float = 30.0
    counts: dict[str, int] = field(default_factory=dict)
    frames: int = 0

    def _add(self, key: str, value: int) -> None:
        self.counts[key] = self.counts.get(key, 0) + int(value)

    def add_frame(self, p: Preprocessed, labels: np.ndarray, previous: np.ndarray | None) -> None:
        """One levelled scan and its label image (previous: the label image and valid mask before)."""
        valid = p.valid
        z, dist = p.z, np.hypot(p.x, p.y)
        near = valid & (np.abs(z) <= self.ground_band_m) & (dist <= self.max_distance_m)
        above = valid & (z >= 0.5) & (z <= 3.0)
        is_ground = np.isin(labels, GROUND)
        self._add("near_ground", near.sum())
        self._add("near_ground_ground", (near & is_ground).sum())
        self._add("above", above.sum())
        self._add("above_non_ground", (above & ~is_ground).sum())
        self._add("returns", valid.sum())
        self._add("person", (valid & (labels == PERSON)).sum())
        if previous is not None:
            prev_labels, prev_valid = previous
            both = valid & prev_valid
            self._add("flicker_pixels", both.sum())
            self._add("flicker_changed", (both & (labels != prev_labels)).sum())
        self.frames += 1

    def result(self) -> dict[str, float | int | None]:
        c = self.counts

        def share(num: str, den: str) -> float | None:
            return round(100.0 * c.get(num, 0) / c[den], 3) if c.get(den) else None

        return {
            "frames": self.frames,
            "returns": c.get("returns", 0),
            "near_ground_ground": share("near_ground_ground", "near_ground"),
            "above_non_ground": share("above_non_ground", "above"),
            "person": share("person", "returns"),
            "flicker": share("flicker_changed", "flicker_pixels"),
        }


def recordings(folder: str | Path) -> list[Path]:
    """Every .osf and .pcap in a folder (sorted), or the one file given."""
    path = Path(folder)
    if path.is_file():
        return [path]
    return sorted(p for p in path.glob("*") if p.suffix.lower() in (".osf", ".pcap"))


@dataclass
class _Sensor:
    name: str
    geometry: object  # SensorGeometry with the levelling extrinsics
    fit: dict[str, float]
    checks: Checks = field(default_factory=Checks)
    previous: tuple[np.ndarray, np.ndarray] | None = None


def _level_sensor(name: str, metadata_json: str, scan) -> _Sensor:
    from forksense.lidar.geometry import SensorGeometry

    raw = preprocess_ranges(
        scan.range_mm, scan.reflectivity, SensorGeometry.from_metadata(metadata_json, np.eye(4))
    )
    pts = np.stack([raw.x[raw.valid], raw.y[raw.valid], raw.z[raw.valid]], axis=1)
    ground = fit_plane(pts)
    fit = {
        "height_m": round(ground.height_m, 3),
        "tilt_deg": round(ground.tilt_deg, 2),
        "ground_share": round(ground.inliers / ground.points, 3),
    }
    return _Sensor(name, SensorGeometry.from_metadata(metadata_json, levelling(ground)), fit)


def _label(model, p: Preprocessed) -> np.ndarray:
    from models.evaluate import predict

    spec = model.spec.model_copy(update={"height": p.shape[0], "width": p.shape[1]})
    return predict(model(pack(p, spec)[None]))[0]


def check_recording(model, path: str | Path, max_frames: int = 20) -> dict:
    """Per sensor of one recording: the ground fit and the checks over its first max_frames frames."""
    from forksense.lidar.ouster_io import RecordingError, open_recording

    path = Path(path)
    sensors: dict[int, _Sensor] = {}
    try:
        with open_recording(path) as rec:
            for index, scan in rec:
                s = sensors.get(index)
                if s is None:
                    s = sensors[index] = _level_sensor(
                        rec.sensor_names[index], rec.metadata_json[index], scan
                    )
                if s.checks.frames >= max_frames:
                    continue
                p = preprocess_ranges(
                    scan.range_mm, scan.reflectivity, s.geometry, **normals_settings(model.spec)
                )
                try:
                    labels = _label(model, p)
                except Exception as exc:  # ORT / torch shape errors: e.g. a fixed-width model, other width
                    raise RealCheckError(
                        f"{path}: the model cannot run a {p.shape[0]}x{p.shape[1]} scan "
                        f"({type(exc).__name__})"
                    ) from None
                s.checks.add_frame(p, labels, s.previous)
                s.previous = (labels, p.valid)
    except RecordingError as exc:
        raise RealCheckError(str(exc)) from None
    return {
        "recording": path.name,
        "sensors": {s.name: {"ground_fit": s.fit, **s.checks.result()} for s in sensors.values()},
    }


def check_all(model, folder: str | Path, max_frames: int = 20) -> list[dict]:
    """check_recording on every recording of a folder; a recording that cannot be checked says why."""
    out = []
    for path in recordings(folder):
        try:
            out.append(check_recording(model, path, max_frames))
        except RealCheckError as exc:
            out.append({"recording": path.name, "error": str(exc)})
    return out


def format_checks(results: list[dict]) -> str:
    lines = [
        f"{'recording':<34}{'sensor':<22}{'near ground':>12}{'0.5-3 m':>9}{'person':>8}{'flicker':>9}"
        "  ground fit"
    ]

    def pct(v) -> str:
        return "-" if v is None else f"{v:.2f}"

    for r in results:
        if "error" in r:
            lines.append(f"{r['recording']:<34}not checked: {r['error']}")
            continue
        for name, s in r["sensors"].items():
            f = s["ground_fit"]
            lines.append(
                f"{r['recording']:<34}{name:<22}{pct(s['near_ground_ground']):>12}"
                f"{pct(s['above_non_ground']):>9}{pct(s['person']):>8}{pct(s['flicker']):>9}"
                f"  h {f['height_m']:.2f} m, tilt {f['tilt_deg']:.1f} deg"
            )
    lines.append(
        "shares in % of returns: near ground labelled ground, 0.5-3 m labelled non-ground, person; "
        "flicker: label changed between consecutive frames ('-': one frame)"
    )
    return "\n".join(lines)
