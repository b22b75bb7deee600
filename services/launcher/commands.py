"""`forksense demo | up | top | echo`: run graphs, watch them, print any stream."""

from __future__ import annotations

import argparse
from pathlib import Path

DEFAULT_DEMO_GRAPH = "deploy/graphs/demo.yaml"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo",
        help="the main job: the whole closed-loop graph on simulated sensors, the shipped model, sim CAN",
        description="Run the whole graph as separate processes on this machine: two simulated OS0-128, "
        "preprocessing, inference with the shipped model, the safety stage on the project's Zenoh CAN "
        "bus with the simulated vehicle controller, and the recorder. Writes DIR/summary.json, "
        "DIR/recording.rrd, DIR/can.log and DIR/logs/ (an earlier run's are replaced). Exits 0 when the "
        "pipeline ran end to end.",
    )
    p.add_argument("--duration", type=float, default=60.0, metavar="S", help="seconds to run (default 60)")
    p.add_argument("--out", type=Path, default=Path("out/demo"), metavar="DIR", help="output folder")
    p.add_argument("--scenario", default="deploy/scenarios/default.yaml", help="scenario YAML")
    p.add_argument("--graph", default=DEFAULT_DEMO_GRAPH, help="graph file (default: %(default)s)")
    p.add_argument("--model", type=Path, help="ONNX model (default: the shipped one)")
    p.add_argument("--no-live", action="store_true", help="no live status table, plain progress lines")
    _viewer_args(p)
    p.add_argument(
        "--recording",
        metavar="SENSOR=FILE[,...]",
        help="recordings as the sensors, e.g. front=drive.osf,rear_down=rear.pcap (FILE@N: sensor N of "
        "a multi-sensor file); sensors not named are left out",
    )
    p.add_argument("--loop", action="store_true", help="with --recording: start each recording again")
    p.add_argument(
        "--rate", type=float, default=1.0, help="with --recording: playback speed (1 = recorded rate)"
    )
    p.add_argument(
        "--original-stamps",
        action="store_true",
        help="with --recording: keep the recorded stamps (default: shifted to now, spacing kept)",
    )
    p.add_argument("--mounts", type=Path, help="sensor mounts YAML (e.g. from forksense calibrate)")
    p.set_defaults(func=_demo)

    p = subparsers.add_parser(
        "up",
        help="run a graph file from deploy/graphs/, supervised, until Ctrl-C",
        description="Start the unit's Zenoh router(s) and each service of GRAPH as its own process; "
        "restart crashed services by their policy; stop everything on Ctrl-C.",
    )
    p.add_argument("graph", help="graph YAML, e.g. deploy/graphs/demo.yaml")
    p.add_argument("--unit", action="append", help="run only this compute unit (repeatable; default all)")
    p.add_argument("--logs", type=Path, help="also write each process's log to DIR/<name>.log")
    p.add_argument("--duration", type=float, help="stop after S seconds (default: run until stopped)")
    _viewer_args(p)
    p.add_argument("--mounts", type=Path, help="sensor mounts YAML for every preprocess and the recorder")
    p.set_defaults(func=_up)

    p = subparsers.add_parser(
        "top", help="live table of services and streams (from Health)", description="Live view of Health."
    )
    _zenoh_args(p)
    p.add_argument("--once", action="store_true", help="print one table after --wait seconds and exit")
    p.add_argument("--wait", type=float, default=2.5, help="seconds to collect before --once prints")
    p.set_defaults(func=_top)

    p = subparsers.add_parser(
        "echo", help="print decoded messages of any stream", description="Print decoded messages of KEY."
    )
    p.add_argument("key", help="key expression, e.g. fk/fk1/safety/command or 'fk/fk1/health/**'")
    _zenoh_args(p)
    p.add_argument("-n", "--count", type=int, default=0, help="stop after N messages (default: never)")
    p.add_argument("--full", action="store_true", help="print Tensor bytes too (default: dtype and shape)")
    p.set_defaults(func=_echo)


def _viewer_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--viewer",
        choices=("web", "native", "none"),
        default="none",
        help="watch it live in rerun: web (a URL on 127.0.0.1 to open, here or through an ssh tunnel), "
        "native (rerun's viewer on this machine's display) or none (default)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SERVICE:KEY=VALUE",
        help="a config override for one service of the graph, e.g. recorder:decimation.points_every_nth=2 "
        "(VALUE read as YAML; repeatable)",
    )


def _zenoh_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", action="append", help="Zenoh endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument("--vehicle", default="fk1")


def _demo(args: argparse.Namespace) -> int:
    from services.launcher.run import run_demo

    return run_demo(args)


def _up(args: argparse.Namespace) -> int:
    from services.launcher.run import run_up

    return run_up(args)


def _top(args: argparse.Namespace) -> int:
    from services.launcher.view import run_top

    return run_top(args)


def _echo(args: argparse.Namespace) -> int:
    from services.launcher.view import run_echo

    return run_echo(args)
