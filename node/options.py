"""The service command-line options, declared once: --config, --set, --zenoh-connect, --zenoh-listen.

`run_service` (node/service.py) parses them with `parse_args`; each `forksense <service>` subcommand
declares the same options with `add_service_options` and hands them on unchanged to its service's
main() as an argv list (`service_argv`). `overrides_from` turns them into the config loader's overrides.
"""

from __future__ import annotations

import argparse
from typing import Any


def add_service_options(p: argparse.ArgumentParser, example: str | None = None) -> argparse.ArgumentParser:
    """Declare the options every service takes; `example` names a shipped config in --config's help."""
    shown = f" (e.g. {example})" if example else " (see deploy/config/)"
    p.add_argument("--config", help=f"YAML config file{shown}")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key (dotted; VALUE parsed as YAML; repeatable)",
    )
    p.add_argument(
        "--zenoh-connect", action="append", metavar="EP", help="Zenoh endpoint to connect to (repeatable)"
    )
    p.add_argument(
        "--zenoh-listen", action="append", metavar="EP", help="Zenoh endpoint to listen on (repeatable)"
    )
    return p


def parse_args(name: str, argv: list[str] | None) -> argparse.Namespace:
    """The service options of `forksense-<name>` from argv (sys.argv[1:] when None)."""
    p = argparse.ArgumentParser(prog=f"forksense-{name}", description=f"forksense {name} service")
    return add_service_options(p).parse_args(argv)


def overrides_from(args: argparse.Namespace) -> dict[str, Any]:
    """The config overrides the options carry: each --set KEY=VALUE (VALUE as YAML; a malformed one is a
    one-line ConfigError) and the --zenoh-* endpoints."""
    from forksense.config import parse_override

    out: dict[str, Any] = dict(parse_override(item) for item in args.set or [])
    if args.zenoh_connect:
        out["zenoh.connect"] = args.zenoh_connect
    if args.zenoh_listen:
        out["zenoh.listen"] = args.zenoh_listen
    return out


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
