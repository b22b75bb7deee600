"""`forksense`: the one command-line entry point.

Each area registers its own subcommands from a small module with `register(subparsers)`; those modules
import heavy dependencies (torch, onnxruntime, rerun) only inside the handlers, so `--help` stays fast.
A handler returns an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules that add subcommands. One line each; a module that is not there yet is skipped.
COMMAND_MODULES = (
    "services.launcher.commands",  # demo, up, top, echo
    "services.ingest.commands",  # ingest, inspect, record
    "services.ingest.sim.commands",  # sim generate, sim picture
    "services.preprocess.commands",  # preprocess
    "services.inference.commands",  # quantize
    "services.safety.commands",  # vehicle-sim
    "services.recorder.commands",  # replay
    "models.commands",  # train, evaluate, export, models
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="forksense",
        description="LiDAR semantic perception for autonomous forklifts: services, tools, training.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and name.startswith(exc.name):
                continue  # that area has no commands yet
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
