"""Read an .rrd back with rerun's own reader and render what it holds to a PNG (no GUI needed).

`read(path)` gives every logged row per entity (capture time, seq, decoded arrays); `render(path, png)`
draws the latest labelled points of every sensor top-down coloured by class with the safety fields,
the label / truth / range / reflectivity / normals images per sensor, and the speed and distance series.
Used by the tests (to check recordings) and by `forksense recorder snapshot`.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from forksense.contracts.classes import CLASSES

# rerun's ChannelDatatype codes (0.31) -> numpy
_DTYPES = {6: np.uint8, 7: np.int8, 8: np.uint16, 9: np.int16, 10: np.uint32, 11: np.int32, 12: np.uint64,
           13: np.int64, 33: np.float16, 34: np.float32, 35: np.float64}  # fmt: skip
_CHANNELS = {None: 1, 1: 1, 2: 3, 3: 4}  # color model: L, RGB, RGBA
_SKIP = {"rerun.controls.RowId", "log_tick", "log_time", "capture", "seq"}


@dataclass
class Row:
    capture_ns: int | None
    seq: int | None
    values: dict[str, object] = field(default_factory=dict)  # component column -> decoded value


def _decode(name: str, column: pa.Array, i: int) -> object:
    cell = column[i]
    if not cell.is_valid:
        return None
    if name.endswith(":positions"):
        return np.asarray(cell.values.flatten().to_numpy(zero_copy_only=False)).reshape(-1, 3)
    if name.endswith(":strips"):
        return [np.asarray(s.values.flatten()).reshape(-1, 3) for s in cell.values]
    if name.endswith(":buffer"):
        return np.asarray(cell.values[0].values.to_numpy(zero_copy_only=False))
    if name.endswith((":class_ids", ":scalars")):
        return cell.values.to_numpy(zero_copy_only=False)
    return cell.as_py()


def read(paths: Path | str | list[Path] | list[str]) -> dict[str, list[Row]]:
    """Entity path -> rows in capture order (static rows first), across one or more files."""
    import rerun.recording

    files = [paths] if isinstance(paths, (str, Path)) else list(paths)
    out: dict[str, list[Row]] = defaultdict(list)
    for path in files:
        for chunk in rerun.recording.load_recording(str(path)).chunks():
            rb = chunk.to_record_batch()
            names = [n for n in rb.schema.names if n not in _SKIP]
            cap = rb.column("capture").cast(pa.int64()) if "capture" in rb.schema.names else None
            seq = rb.column("seq") if "seq" in rb.schema.names else None
            for i in range(rb.num_rows):
                row = Row(
                    cap[i].as_py() if cap is not None else None,
                    seq[i].as_py() if seq is not None else None,
                    {n: _decode(n, rb.column(n), i) for n in names},
                )
                out[chunk.entity_path].append(row)
    for rows in out.values():
        rows.sort(key=lambda r: (r.capture_ns is not None, r.capture_ns or 0))
    return dict(out)


def image(row: Row, archetype: str) -> np.ndarray:
    """The H x W (x C) array of an Image / DepthImage / SegmentationImage row."""
    fmt = row.values[f"{archetype}:format"][0]
    dtype = _DTYPES[fmt["channel_datatype"]]
    channels = _CHANNELS[fmt.get("color_model")]
    flat = row.values[f"{archetype}:buffer"].view(dtype)
    shape = (fmt["height"], fmt["width"]) + ((channels,) if channels > 1 else ())
    return flat.reshape(shape)


def depth_m(row: Row) -> np.ndarray:
    """A DepthImage row in metres (its `meter` says how many stored units make one metre)."""
    meter = (row.values.get("DepthImage:meter") or [1.0])[0]
    return image(row, "DepthImage").astype(np.float32) / np.float32(meter)


def points(ent: dict[str, list[Row]], sensor: str) -> list[tuple[int | None, np.ndarray, np.ndarray]]:
    """(capture ns, N x 3 positions, N class ids) of each segmentation of `sensor` the recording holds:
    vehicle/points/<sensor> and vehicle/ground/<sensor> (logged together, one row each) joined."""
    out = []
    above, ground = ent.get(f"/vehicle/points/{sensor}", []), ent.get(f"/vehicle/ground/{sensor}", [])
    for a, g in zip(above, ground or [None] * len(above), strict=True):
        parts = [r for r in (a, g) if r is not None]
        xyz = np.concatenate([r.values["Points3D:positions"] for r in parts])
        ids = np.concatenate([r.values["Points3D:class_ids"] for r in parts])
        out.append((a.capture_ns, xyz, ids))
    return out


def class_colors() -> np.ndarray:
    colors = np.zeros((256, 3))
    for c in CLASSES:
        colors[c.id] = np.asarray(c.color) / 255.0
    return colors


def sensors_in(entities: dict[str, list[Row]]) -> list[str]:
    return sorted({p.split("/")[3] for p in entities if p.startswith("/vehicle/points/")} |
                  {p.split("/")[2] for p in entities if p.startswith("/images/")})  # fmt: skip


def render(path: Path | str | list[Path], png: Path | str, extent_m: float = 20.0) -> Path:
    """Draw the latest data of a recording to `png` (matplotlib, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ent = read(path)
    sensors = sensors_in(ent) or ["-"]
    kinds = [k for k in ("labels", "truth", "range", "reflectivity", "normals")
             if any(f"/images/{s}/{k}" in ent for s in sensors)] or ["labels"]  # fmt: skip
    fig = plt.figure(figsize=(8 + 6 * len(sensors), 10))
    grid = fig.add_gridspec(len(kinds) + 2, 1 + len(sensors), width_ratios=[1.4] + [1.0] * len(sensors))
    t0 = min((r.capture_ns for rows in ent.values() for r in rows if r.capture_ns), default=0)
    _top_down(fig.add_subplot(grid[: len(kinds), 0]), ent, sensors, extent_m, t0)
    for si, sensor in enumerate(sensors):
        for ki, kind in enumerate(kinds):
            ax = fig.add_subplot(grid[ki, 1 + si])
            _image_panel(ax, ent.get(f"/images/{sensor}/{kind}"), f"{sensor} {kind}", kind, t0)
    _series(fig.add_subplot(grid[len(kinds) :, :]), ent)
    fig.tight_layout()
    out = Path(png)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def _top_down(ax, ent: dict[str, list[Row]], sensors: list[str], extent_m: float, t0_ns: int) -> None:
    colors = class_colors()
    for sensor in sensors:
        scans = points(ent, sensor)
        if scans:
            capture_ns, xyz, ids = scans[-1]
            ax.scatter(xyz[:, 0], xyz[:, 1], s=1.5, c=colors[ids], marker=".", linewidths=0)
            ax.set_title(f"t = {((capture_ns or t0_ns) - t0_ns) * 1e-9:+.2f} s", fontsize=9)
    for name, color in (("slow", "orange"), ("stop", "red")):
        rows = ent.get(f"/vehicle/fields/{name}")
        for strip in (rows[-1].values.get("LineStrips3D:strips") or []) if rows else []:
            ax.plot(strip[:, 0], strip[:, 1], color=color, lw=2, label=f"{name} field")
    from matplotlib.patches import Rectangle

    ax.add_patch(Rectangle((-0.6, -0.6), 2.9, 1.2, fc="none", ec="k", label="truck"))
    for c in CLASSES[1:]:
        ax.scatter([], [], color=np.asarray(c.color) / 255, label=c.name, s=20)
    ax.set(xlim=(-extent_m, extent_m), ylim=(-extent_m, extent_m), aspect="equal")
    ax.set(xlabel="x forward [m]", ylabel="y left [m]")
    ax.set_title("labelled points, vehicle frame, top-down: " + ax.get_title(), fontsize=10)
    ax.legend(loc="lower left", fontsize=7, markerscale=1)


def _image_panel(ax, rows: list[Row] | None, title: str, kind: str, t0_ns: int) -> None:
    ax.set_axis_off()
    if not rows:
        ax.set_title(f"{title}: not recorded", fontsize=9)
        return
    last = rows[-1]  # decimated streams show their own latest, so each title says when
    ax.set_title(f"{title}  (t = {((last.capture_ns or t0_ns) - t0_ns) * 1e-9:+.2f} s)", fontsize=9)
    if kind in ("labels", "truth"):
        ax.imshow(class_colors()[image(last, "SegmentationImage")], aspect="auto", interpolation="nearest")
    elif kind == "range":
        ax.imshow(depth_m(last), cmap="turbo", aspect="auto", interpolation="nearest")
    else:
        img = image(last, "Image")
        ax.imshow(img, cmap="gray" if img.ndim == 2 else None, aspect="auto", interpolation="nearest")


def _series(ax, ent: dict[str, list[Row]]) -> None:
    paths = ("/plots/speed/speed_mps", "/plots/speed/speed_cap_mps", "/plots/distance/nearest_person_m")
    series = {p: [r for r in ent.get(p, []) if r.capture_ns is not None] for p in paths}
    events = [r for r in ent.get("/safety/log", []) if r.capture_ns is not None]
    stamps = [r.capture_ns for rows in (*series.values(), events) for r in rows[:1]]
    if not stamps:
        return
    t0 = min(stamps)  # one time axis for the series and the events
    for path, rows in series.items():
        if rows:
            t = [(r.capture_ns - t0) * 1e-9 for r in rows]
            ax.plot(t, [float(r.values["Scalars:scalars"][0]) for r in rows], label=path.rsplit("/", 1)[1])
    for r in events[-12:]:  # each safety state change at its own time, not piled up at one edge
        t = (r.capture_ns - t0) * 1e-9
        ax.axvline(t, color="0.6", lw=0.8, ls=":")
        text = str(r.values["TextLog:text"][0])
        ax.annotate(
            text[:40], (t, 0.98), xycoords=("data", "axes fraction"), rotation=90, va="top", fontsize=6
        )
    ax.set(xlabel="capture time [s]", title="speed / cap / person distance")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
