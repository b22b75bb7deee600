"""`forksense preprocess PATH --out DIR`: offline preprocessing of a recording (docs/design.md).

PATH is a .pcap (metadata JSON beside it) or .osf recording, or a SemanticKITTI-layout folder. Every
complete frame of every sensor becomes `DIR/<sensor>_<NNNNNN>.npz` (KITTI: `DIR/<SS>_<sensor>_<NNNNNN>.npz`)
holding the H x W arrays x, y, z, range, reflectivity, nx, ny, nz (float32) and valid (bool), destaggered,
in the vehicle frame. `DIR/preprocess.json` records the settings used. Exit 0, or 2 with one line on
stderr for input it cannot read.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "preprocess",
        help="recording (pcap/OSF/SemanticKITTI folder) -> one .npz per frame and sensor",
        description=__doc__.split("\n\n")[1],
    )
    p.add_argument("path", type=Path, help=".pcap, .osf or a SemanticKITTI-layout folder")
    p.add_argument("--out", type=Path, required=True, help="output folder (created)")
    p.add_argument(
        "--sensor",
        action="append",
        default=[],
        metavar="ID",
        help="mount the recording's sensors (in its order) as these sensor ids of --mounts, e.g. "
        "--sensor front; default: identity for recordings, forksense.json for KITTI folders",
    )
    p.add_argument(
        "--mounts",
        type=Path,
        default=None,
        metavar="YAML",
        help="the mounts file the --sensor ids are read from (default: deploy/config/mounts.yaml)",
    )
    p.add_argument(
        "--model-card",
        type=Path,
        default=None,
        metavar="CARD",
        help="take the normals method and depth-jump thresholds from this model card's input "
        "(default: the InputSpec defaults, as the shipped preprocess configs)",
    )
    p.add_argument("--normals", choices=("forward", "scharr"), default=None, help="override the method")
    p.add_argument("--limit", type=int, default=None, help="stop after this many frames")
    p.add_argument("--meta", type=Path, default=None, help="metadata JSON of a pcap (default: beside it)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from forksense.config import ConfigError
    from forksense.lidar.geometry import PreprocessError
    from forksense.lidar.kitti import KittiFormatError
    from forksense.lidar.ouster_io import RecordingError

    try:
        args.normals_kw = _normals_settings(args.model_card, args.normals)
        mounts = _load_mounts(args.sensor, args.mounts)
        args.out.mkdir(parents=True, exist_ok=True)
        if args.path.is_dir():
            written = _run_kitti(args, mounts)
        else:
            written = _run_recording(args, mounts)
    except (RecordingError, KittiFormatError, ConfigError, PreprocessError, OSError) as exc:
        print(f"forksense preprocess: {exc}", file=sys.stderr)
        return 2
    print(
        f"wrote {sum(written.values())} frames to {args.out}: "
        + ", ".join(f"{k} {v}" for k, v in written.items())
    )
    return 0


def _normals_settings(card_path: Path | None, method: str | None) -> dict:
    """preprocess_* normals keywords from the model card's InputSpec (or the defaults), one source."""
    from forksense.config import ConfigError
    from forksense.contracts.modelcard import CardError, InputSpec, read_card
    from forksense.lidar.preprocessing import normals_settings

    spec = InputSpec()
    if card_path is not None:
        try:
            spec = read_card(card_path).input
        except CardError as exc:
            raise ConfigError(str(exc)) from None
    kw = normals_settings(spec)
    if method is not None:
        kw["normals"] = method
    return kw


def _load_mounts(sensors: list[str], path: Path | None) -> list:
    """The 4x4 of each named sensor from the mounts file (ConfigError naming the file otherwise)."""
    from forksense.config import ConfigError
    from forksense.lidar.mounts import DEFAULT_MOUNTS_FILE, MountsError, mount_of

    if path is not None and not sensors:
        raise ConfigError(f"{path}: --mounts needs --sensor ID for each sensor of the recording")
    try:
        return [mount_of(s, path or DEFAULT_MOUNTS_FILE).transform() for s in sensors]
    except MountsError as exc:
        raise ConfigError(str(exc)) from None


def _mount_for(mounts, index: int, sensors: int, path: Path):
    import numpy as np

    from forksense.config import ConfigError

    if not mounts:
        return np.eye(4)
    if len(mounts) != sensors:
        raise ConfigError(f"{path}: {sensors} sensors but {len(mounts)} --sensor ids given")
    return mounts[index]


def _save(out: Path, name: str, p) -> None:
    import numpy as np

    np.savez_compressed(out / f"{name}.npz", **p.as_npz_dict())


def _run_recording(args, mounts) -> dict[str, int]:
    from tqdm import tqdm

    from forksense.lidar.geometry import SensorGeometry
    from forksense.lidar.ouster_io import open_recording
    from forksense.lidar.preprocessing import preprocess_ranges

    written: dict[str, int] = {}
    names = args.sensor or None  # files named by the sensor ids given, else by the recording's names
    with open_recording(args.path, meta=args.meta, sensor_names=names) as rec:
        n = len(rec.sensor_info)
        extrinsics = [_mount_for(mounts, i, n, args.path) for i in range(n)]
        geos = [
            SensorGeometry.from_metadata(m, t) for m, t in zip(rec.metadata_json, extrinsics, strict=True)
        ]
        _write_settings(args, {rec.sensor_names[i]: extrinsics[i] for i in range(n)})
        for index, scan in tqdm(rec, desc="preprocess", unit="frame", total=args.limit, file=sys.stderr):
            p = preprocess_ranges(scan.range_mm, scan.reflectivity, geos[index], **args.normals_kw)
            count = written.get(scan.sensor, 0)
            _save(args.out, f"{scan.sensor}_{count:06d}", p)
            written[scan.sensor] = count + 1
            if args.limit is not None and sum(written.values()) >= args.limit:
                break
    return written


def _run_kitti(args, mounts) -> dict[str, int]:
    from tqdm import tqdm

    from forksense.config import ConfigError
    from forksense.lidar.kitti import KittiDataset
    from forksense.lidar.preprocessing import preprocess_points

    if len(mounts) > 1:
        raise ConfigError(f"{args.path}: a KITTI folder takes one --sensor id (or none), got {len(mounts)}")
    data = KittiDataset(args.path, require_labels=False, check_label_ids=False)
    written: dict[str, int] = {}
    total = len(data) if args.limit is None else min(args.limit, len(data))
    used: dict[str, object] = {}
    for i in tqdm(range(total), desc="preprocess", unit="frame", file=sys.stderr):
        frame = data.read(i)
        T = mounts[0] if mounts else frame.extrinsics  # forksense.json's (identity without one)
        used.setdefault(frame.sensor, T)
        p = preprocess_points(frame.xyz_m, frame.reflectivity, T, **args.normals_kw)
        _save(args.out, f"{frame.sequence:02d}_{frame.sensor}_{frame.index:06d}", p)
        written[frame.sensor] = written.get(frame.sensor, 0) + 1
    _write_settings(args, used)
    return written


def _write_settings(args, extrinsics_by_sensor: dict) -> None:
    settings = {
        "source": str(args.path),
        "normals": args.normals_kw,
        "arrays": ["x", "y", "z", "range", "reflectivity", "nx", "ny", "nz", "valid"],
        "frame": "vehicle (ISO 8855), destaggered",
        "extrinsics": {k: [list(map(float, row)) for row in v] for k, v in extrinsics_by_sensor.items()},
    }
    (args.out / "preprocess.json").write_text(json.dumps(settings, indent=2) + "\n")
