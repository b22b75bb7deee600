"""CLI: `forksense safety` (the safety service) and `forksense vehicle-sim` (the simulated truck controller).

Both take the service runtime's options (--config, --set, --zenoh-connect, --zenoh-listen) and hand them
on to the service's main(). Heavy imports happen in the handlers.
"""

from __future__ import annotations

import argparse

from node.options import service_argv


def _safety(args: argparse.Namespace) -> int:
    from services.safety.service import main

    return main(service_argv(args))


def _vehicle_sim(args: argparse.Namespace) -> int:
    from services.vehicle.service import main

    return main(service_argv(args))


def register(subparsers: argparse._SubParsersAction) -> None:
    for name, func, text, example in (
        (
            "safety",
            _safety,
            "the safety service: segmentation + vehicle state -> cyclic CAN SafetyCommand",
            "deploy/config/safety_gpu.yaml",
        ),
        (
            "vehicle-sim",
            _vehicle_sim,
            "simulated truck controller on the CAN bus (closed loop with the sim)",
            "deploy/config/vehicle_sim.yaml",
        ),
    ):
        p = subparsers.add_parser(name, help=text, description=f"{text}.")
        p.add_argument("--config", help=f"YAML config (e.g. {example})")
        p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key (dotted)")
        p.add_argument("--zenoh-connect", action="append", metavar="EP", help="Zenoh endpoint to connect to")
        p.add_argument("--zenoh-listen", action="append", metavar="EP", help="Zenoh endpoint to listen on")
        p.set_defaults(func=func)
