"""CLI glue shared by the `forksense <service>` subcommands: the runtime's options handed on unchanged.

A subcommand takes --config, --set, --zenoh-connect and --zenoh-listen (the options of
node.runtime) and calls its service's main() with them as an argv list.
"""

from __future__ import annotations

import argparse


def service_argv(args: argparse.Namespace) -> list[str]:
    """The runtime argv for a service's main(): --config once, each --set/--zenoh-* value as given."""
    argv = ["--config", args.config] if args.config else []
    for flag, values in (
        ("--set", args.set),
        ("--zenoh-connect", args.zenoh_connect),
        ("--zenoh-listen", args.zenoh_listen),
    ):
        for value in values or []:
            argv += [flag, value]
    return argv
