"""CLI: `forksense vehicle-sim`, the simulated truck controller on the CAN bus, and `forksense can reset`,
the operator's reset button as that controller sends it (services/vehicle/reset.py).

It takes the service runtime's options (node/options.py) and hands them on to the service's main().
Heavy imports happen in the handler.
"""

from __future__ import annotations

import argparse
import sys
import time

from node.options import add_service_options, service_argv


def _vehicle_sim(args: argparse.Namespace) -> int:
    from services.vehicle.service import main

    return main(service_argv(args))


def _can_reset(args: argparse.Namespace) -> int:
    from forksense.can import dbc
    from node.can.interface import CanBusSettings, open_bus
    from node.can.log import FrameLog
    from services.vehicle.reset import SETTLE_S, send_press

    settings = CanBusSettings(
        interface=args.interface, channel=args.channel, zenoh_connect=args.connect or ["tcp/127.0.0.1:7447"]
    )
    codec = dbc.CanCodec(dbc.load_database())
    try:
        bus = open_bus(settings, vehicle=args.vehicle)
    except Exception as exc:  # noqa: BLE001 -- no bus: one line, not a traceback
        print(f"forksense can reset: cannot open the {args.interface} bus: {exc}", file=sys.stderr)
        return 1
    try:
        if args.interface == "zenoh":
            time.sleep(SETTLE_S)
        n = send_press(bus, codec, FrameLog(None))
    finally:
        bus.shutdown()
    key = f"fk/{args.vehicle}/can/{args.channel}" if args.interface == "zenoh" else args.channel
    print(f"forksense can reset: one reset press sent ({n} OperatorReset frames on {key})")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    text = "simulated truck controller on the CAN bus (closed loop with the sim)"
    p = subparsers.add_parser("vehicle-sim", help=text, description=f"{text}.")
    add_service_options(p, "deploy/config/vehicle_sim.yaml")
    p.set_defaults(func=_vehicle_sim)

    text = "CAN tools of the truck controller's side"
    p = subparsers.add_parser("can", help=text, description=f"{text}.")
    can_sub = p.add_subparsers(dest="can_command", metavar="COMMAND")
    text = "send one operator reset press (OperatorReset), as the truck controller relays the button"
    r = can_sub.add_parser(
        "reset",
        help=text,
        description=f"{text}: clears a latched FAULT, and a person STOP with release.person_release: "
        "manual, if the truck is at standstill (docs/safety.md).",
    )
    r.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="EP",
        help="Zenoh endpoint of the graph's router (default tcp/127.0.0.1:7447, `forksense up`'s)",
    )
    r.add_argument("--vehicle", default="fk1", help="whose CAN keys, fk/VEHICLE/can/CHANNEL (default fk1)")
    r.add_argument("--channel", default="vcan0", help="CAN channel (default vcan0)")
    r.add_argument("--interface", choices=["zenoh", "socketcan"], default="zenoh", help="default zenoh")
    r.set_defaults(func=_can_reset)
