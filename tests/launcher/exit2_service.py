"""A service whose input is wrong at run time: it says so in its log and exits 2 (a configuration error)."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    print("2026-12-18 00:00:00,000 E [bad] bad: /nowhere/drive.osf: no such file", flush=True)
    return 2


if __name__ == "__main__":
    sys.exit(main())
