"""A Zenoh router process (router mode of the zenoh package), started first by the launcher.

Listens only where it is told (loopback in every config this project ships), multicast off.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from node.session import ZenohSettings, open_session


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="forksense-router", description="Zenoh router for one compute unit")
    p.add_argument("--config", type=Path, help="router JSON5 (default deploy/zenoh/router.json5)")
    p.add_argument("--listen", action="append", help="endpoint to listen on, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--connect", action="append", help="router of another unit to connect to")
    args = p.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    settings = ZenohSettings(config_file=args.config, mode="router", listen=args.listen, connect=args.connect)
    try:
        session = open_session(settings)
    except Exception as exc:  # zenoh raises ZError for a busy port or a bad config
        print(f"forksense router: cannot start: {exc}", file=sys.stderr)
        return 1
    print(
        f"router {session.zid()} listening on {args.listen or 'config endpoints'}",
        file=sys.stderr,
        flush=True,
    )
    stop.wait()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
