"""`forksense recorder run|snapshot` and `forksense view`: the recorder service, a PNG of what an .rrd
holds, and recordings in rerun's web viewer on 127.0.0.1 (view.py).

rerun, zenoh and matplotlib are imported inside the handlers so `forksense --help` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from node.options import add_service_options, service_argv


def _run(args: argparse.Namespace) -> int:
    from services.recorder.service import main

    return main(service_argv(args))


def _snapshot(args: argparse.Namespace) -> int:
    from services.recorder import snapshot

    missing = [p for p in args.rrd if not Path(p).is_file()]
    if missing:
        print(f"forksense recorder snapshot: {missing[0]}: no such file", file=sys.stderr)
        return 2
    try:
        out = snapshot.render(args.rrd, args.out, extent_m=args.extent_m)
    except (OSError, ValueError, KeyError) as exc:
        print(f"forksense recorder snapshot: {args.rrd[0]}: cannot read: {exc}", file=sys.stderr)
        return 2
    print(out)
    return 0


def _view(args: argparse.Namespace) -> int:
    from services.recorder import view

    return view.run(args.recordings, args.duration)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("recorder", help="record streams to rerun (.rrd / live viewer), render .rrd")
    sub = p.add_subparsers(dest="recorder_command", metavar="ACTION", required=True)
    run = sub.add_parser("run", help="run the recorder service (until SIGINT/SIGTERM)")
    add_service_options(run, "deploy/config/recorder.yaml")
    run.set_defaults(func=_run)
    snap = sub.add_parser("snapshot", help="render an .rrd (points top-down, images, series) to PNG")
    snap.add_argument("rrd", nargs="+", help="one or more .rrd files (rotated parts of one recording)")
    snap.add_argument("--out", default="snapshot.png", help="PNG to write")
    snap.add_argument("--extent-m", type=float, default=20.0, help="half width of the top-down view")
    snap.set_defaults(func=_snapshot)
    v = subparsers.add_parser(
        "view",
        help="open recordings (.rrd) in rerun's web viewer on 127.0.0.1",
        description="Serve the .rrd files and rerun's web viewer on 127.0.0.1 with the forksense layout, "
        "print the URL to open (and the ssh tunnel for another machine), until Ctrl-C. Both rerun processes "
        "idle.",
    )
    v.add_argument("recordings", nargs="+", type=Path, help="recording.rrd [recording.001.rrd ...]")
    v.add_argument("--duration", type=float, help="stop after S seconds (default: run until stopped)")
    v.set_defaults(func=_view)
