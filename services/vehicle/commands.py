"""CLI: `forksense vehicle-sim`, the simulated truck controller on the CAN bus.

It takes the service runtime's options (node/options.py) and hands them on to the service's main().
Heavy imports happen in the handler.
"""

from __future__ import annotations

import argparse

from node.options import add_service_options, service_argv


def _vehicle_sim(args: argparse.Namespace) -> int:
    from services.vehicle.service import main

    return main(service_argv(args))


def register(subparsers: argparse._SubParsersAction) -> None:
    text = "simulated truck controller on the CAN bus (closed loop with the sim)"
    p = subparsers.add_parser("vehicle-sim", help=text, description=f"{text}.")
    add_service_options(p, "deploy/config/vehicle_sim.yaml")
    p.set_defaults(func=_vehicle_sim)
