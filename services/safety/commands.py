"""CLI: `forksense safety`, the safety service.

It takes the service runtime's options (node/options.py) and hands them on to the service's main().
Heavy imports happen in the handler.
"""

from __future__ import annotations

import argparse

from node.options import add_service_options, service_argv


def _safety(args: argparse.Namespace) -> int:
    from services.safety.service import main

    return main(service_argv(args))


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    text = "the safety service: segmentation + vehicle state -> cyclic CAN SafetyCommand"
    p = subparsers.add_parser("safety", help=text, description=f"{text}.")
    add_service_options(p, "deploy/config/safety_gpu.yaml")
    p.set_defaults(func=_safety)
