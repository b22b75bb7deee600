"""`forksense ingest | inspect | record | replay`: the ingest area's subcommands.

Handlers import heavy libraries (ouster-sdk, zenoh) only when they run, so `forksense --help` stays fast.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from node.options import add_service_options, service_argv


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("inspect", help="what a recording is: sensors, mode, frames, valid returns")
    p.add_argument("path", help="an Ouster .pcap (JSON beside it) or .osf file, or a SemanticKITTI folder")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--meta", help="metadata JSON of a pcap, if not beside it")
    p.add_argument(
        "--model", type=Path, help="say whether the sensors fit this model (default: the shipped one)"
    )
    p.set_defaults(func=cmd_inspect)

    p = subparsers.add_parser(
        "calibrate",
        help="roll, pitch and height of each sensor of a recording from a ground-plane fit -> mounts YAML",
        description="Fit the ground plane over the first frames of each sensor (robust: RANSAC, then least "
        "squares on its inliers) and write a mounts file that levels it at z = 0. Yaw and x/y are kept "
        "from --mounts (or given here). Use the result with demo/up/preprocess/segment --mounts.",
    )
    p.add_argument("path", type=Path, help=".pcap (JSON beside it) or .osf")
    p.add_argument("--out", type=Path, required=True, help="the mounts YAML to write")
    p.add_argument("--mounts", type=Path, help="existing mounts file: yaw, x, y and other sensors kept")
    p.add_argument("--sensor", help="names for the recording's sensors in its order, e.g. front,rear_down")
    p.add_argument("--frames", type=int, default=10, help="frames per sensor to fit (default 10)")
    p.add_argument("--yaw", type=float, help="yaw in degrees for every calibrated sensor")
    p.add_argument("--x", type=float, help="x position (m, vehicle frame) for every calibrated sensor")
    p.add_argument("--y", type=float, help="y position (m, vehicle frame) for every calibrated sensor")
    p.add_argument("--meta", help="metadata JSON of a pcap, if not beside it")
    p.set_defaults(func=cmd_calibrate)

    text = "the ingest service of one sensor: live UDP, a recording or the simulator -> LidarScan"
    p = subparsers.add_parser("ingest", help=text, description=f"{text}.")
    add_service_options(p, "deploy/config/ingest_front.yaml")
    p.set_defaults(func=cmd_ingest)

    p = subparsers.add_parser("record", help="record the ingested scan streams (and ground truth) to OSF")
    p.add_argument("--out", required=True, type=Path, help="the .osf file to write")
    p.add_argument("--sensors", required=True, help="comma-separated sensor ids, e.g. front,rear_down")
    p.add_argument("--duration", type=float, help="seconds to record (default: until Ctrl-C)")
    p.add_argument("--frames", type=int, help="stop after this many frames in all")
    p.add_argument("--no-labels", action="store_true", help="do not write ground-truth label fields")
    _bus_args(p)
    p.set_defaults(func=cmd_record)

    p = subparsers.add_parser("replay", help="publish a recording's scans again on their streams")
    p.add_argument("path", type=Path, help=".osf or .pcap (JSON beside it)")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor (1 = real time, 0 = flat out)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--restamp", action="store_true", help="shift stamps to now (default: original stamps)")
    p.add_argument("--meta", help="metadata JSON of a pcap, if not beside it")
    p.add_argument(
        "--sensor",
        help="sensor name(s) to publish under, comma-separated in the recording's sensor order, e.g. "
        "front or front,rear_down (default: the names forksense recorded, else the serial numbers)",
    )
    _bus_args(p)
    p.set_defaults(func=cmd_replay)


def _bus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", default=None, help="vehicle id (default from the config defaults)")
    p.add_argument("--zenoh-connect", action="append", help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--zenoh-listen", action="append", help="Zenoh endpoint to listen on (repeatable)")


def _service(name: str, args: argparse.Namespace):
    """A runtime Service for a tool (health, liveliness, clean Zenoh shutdown), stopped by SIGINT/TERM."""
    import signal

    from forksense.config import ServiceSettings
    from node.runtime import Service, setup_logging
    from node.session import ZenohSettings
    from services.ingest.counters import COUNTERS

    zenoh = ZenohSettings(connect=args.zenoh_connect, listen=args.zenoh_listen)
    settings = ServiceSettings(zenoh=zenoh, **({"vehicle": args.vehicle} if args.vehicle else {}))
    svc = Service(name, settings, counters=COUNTERS)
    setup_logging(settings.log_level, name)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, svc.stop)
    return svc.open()


def cmd_ingest(args: argparse.Namespace) -> int:
    from services.ingest.service import main

    return main(service_argv(args))


def cmd_record(args: argparse.Namespace) -> int:
    from forksense.lidar.ouster_io import RecordingError
    from services.ingest.playback import record

    sensors = [s for s in args.sensors.split(",") if s]
    svc = _service("record", args)
    try:
        labels = False if args.no_labels else None
        summary = record(svc, args.out, sensors, args.duration, args.frames, labels)
    except (RecordingError, ValueError) as exc:
        return _fail("record", exc)
    finally:
        svc.close()
    print(json.dumps(summary))
    return 0 if sum(summary["frames"].values()) else 1


def cmd_replay(args: argparse.Namespace) -> int:
    from forksense.lidar.ouster_io import RecordingError
    from services.ingest.playback import replay

    _quiet_ouster()
    svc = _service("replay", args)
    try:
        sensors = [n for n in args.sensor.split(",") if n] if args.sensor else None
        summary = replay(svc, args.path, args.rate, args.loop, args.restamp, args.meta, sensors)
    except RecordingError as exc:
        return _fail("replay", exc)
    finally:
        svc.close()
    print(json.dumps(summary))
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    from forksense.lidar.calibration import CalibrationError
    from forksense.lidar.mounts import MountsError
    from forksense.lidar.ouster_io import RecordingError
    from services.ingest.calibrate import calibrate, write_mounts

    _quiet_ouster()
    names = [n for n in args.sensor.split(",") if n] if args.sensor else None
    try:
        cals, mounts = calibrate(
            args.path, args.frames, args.mounts, names, args.yaw, args.x, args.y, args.meta
        )
        write_mounts(args.out, mounts, cals, args.path)
    except (RecordingError, MountsError, CalibrationError, OSError) as exc:
        return _fail("calibrate", exc)
    for c in cals:
        print(c.line())
    print(f"wrote {args.out} ({len(mounts)} mounts); use it with --mounts {args.out}")
    return 0


def _fail(command: str, exc: Exception) -> int:
    print(f"forksense {command}: {exc}", file=sys.stderr)
    return 2


def cmd_inspect(args: argparse.Namespace) -> int:
    from forksense.lidar.kitti import KittiFormatError
    from forksense.lidar.ouster_io import RecordingError
    from services.ingest.inspect import inspect_path

    _quiet_ouster()
    try:
        summary = inspect_path(args.path, args.meta)
        model_fit(summary, args.model)
    except (KittiFormatError, RecordingError) as exc:
        return _fail("inspect", exc)
    if args.json:
        print(json.dumps(summary))
        return 0
    fraction = summary["valid_return_fraction"]
    print(
        f"{summary['path']}: {summary['format']}, {summary['frames']} complete frames "
        f"({summary['incomplete_frames']} incomplete), valid returns {fraction:.1%}"
    )
    for s in summary["sensors"]:
        mode = f"{s.get('mode', '')} {s.get('profile', '')}".strip()
        print(
            f"  {s['product']} sn {s['serial']}: {s['rows']} x {s['columns']} @ {s['fps']} Hz {mode}, "
            f"{s['frames']} frames"
        )
        if "model_fit" in s:
            print(f"    {s['model_fit']}")
    return 0


def model_fit(summary: dict, model: Path | None) -> None:
    """Each sensor entry gets 'model_fit': whether its rows and width are ones the model takes."""
    from forksense.contracts.modelcard import ModelCard, card_path
    from forksense.lidar.ouster_io import RecordingError
    from forksense.paths import SHIPPED_MODELS_DIR

    if model is None:
        found = sorted(p for p in SHIPPED_MODELS_DIR.glob("*.onnx") if not p.stem.endswith("_int8"))
        if not found:
            return
        model = found[0]
    try:
        card = ModelCard.load(card_path(model))
    except (OSError, ValueError) as exc:
        raise RecordingError(
            f"{card_path(model)}: model card cannot be read: {str(exc).splitlines()[0]}"
        ) from None
    for s in summary["sensors"]:
        problem = card.input.shape_mismatch(s["rows"], s["columns"], "sensor")
        s["model_fit"] = (
            f"does not fit {model.name}: {problem}"
            if problem
            else f"fits {model.name} (takes {card.input.describe_shape()})"
        )


def _quiet_ouster() -> None:
    """Keep ouster-sdk's console warnings (e.g. about legacy OSF collation) out of the tool's output."""
    from ouster.sdk import core

    core.init_logger("error")
