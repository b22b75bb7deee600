"""`forksense`: the one command-line entry point.

Each area registers its own subcommands from a small module with `register(subparsers)`; those modules
import heavy dependencies (torch, onnxruntime, rerun) only inside the handlers, so `--help` stays fast.
A handler returns an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules that add subcommands, one line each. Every one must import: a module that does not is an
# error of the installation (a missing dependency, a broken edit), never a command quietly missing.
COMMAND_MODULES = (
    "services.launcher.commands",  # demo, up, top, echo
    "services.ingest.commands",  # ingest, inspect, record, replay
    "services.ingest.sim.commands",  # sim generate, sim picture
    "services.preprocess.commands",  # preprocess
    "services.inference.commands",  # inference, quantize
    "services.safety.commands",  # safety
    "services.vehicle.commands",  # vehicle-sim, can reset
    "services.recorder.commands",  # recorder run, recorder snapshot
    "models.commands",  # train, evaluate, export, models
)


class CommandModuleError(RuntimeError):
    """A command module that does not import (or has no `register`): one line naming it and why."""


def build_parser(modules: tuple[str, ...] | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="forksense",
        description="LiDAR semantic perception for autonomous forklifts: services, tools, training.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES if modules is None else modules:
        try:
            register = importlib.import_module(name).register
        except Exception as exc:  # any failure to import is reported, whatever its kind
            raise CommandModuleError(
                f"command module {name} does not import: {type(exc).__name__}: {exc}"
            ) from exc
        register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        parser = build_parser()
    except CommandModuleError as exc:
        print(f"forksense: {exc}", file=sys.stderr)
        return 1
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
