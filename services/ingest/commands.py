"""`forksense ingest | inspect | record | replay`: the ingest area's subcommands.

Handlers import heavy libraries (ouster-sdk, zenoh) only when they run, so `forksense --help` stays fast.
"""

from __future__ import annotations

import argparse
import json
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("inspect", help="what a recording is: sensors, mode, frames, valid returns")
    p.add_argument("path", help="an Ouster .pcap (JSON beside it) or .osf file, or a SemanticKITTI folder")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_inspect)


def _fail(command: str, exc: Exception) -> int:
    print(f"forksense {command}: {exc}", file=sys.stderr)
    return 2


def cmd_inspect(args: argparse.Namespace) -> int:
    from services.common.lidar.kitti import KittiFormatError
    from services.common.lidar.ouster_io import RecordingError
    from services.ingest.inspect import inspect_path

    _quiet_ouster()
    try:
        summary = inspect_path(args.path)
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
        print(f"  {s['product']} sn {s['serial']}: {s['rows']} x {s['columns']} @ {s['fps']} Hz {mode}, "
              f"{s['frames']} frames")  # fmt: skip
    return 0


def _quiet_ouster() -> None:
    """Keep ouster-sdk's console warnings (e.g. about legacy OSF collation) out of the tool's output."""
    from ouster.sdk import core

    core.init_logger("error")
