"""`python -m tests.common.runtime_peer_relay`: the runtime test's relay peer as a module with main(argv),
so that a graph file can name it (tests/launcher/test_cli_up.py)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from runtime_peer import PeerSettings, relay  # noqa: E402

from node.runtime import run_service  # noqa: E402

CONFIG_MODEL = PeerSettings


def main(argv: list[str] | None = None) -> int:
    return run_service("relay", PeerSettings, relay, argv)


if __name__ == "__main__":
    sys.exit(main())
