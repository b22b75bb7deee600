"""Fixtures of the deployment tests: the certificates and the three unit routers (deploy_support.py)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from deploy_support import Unit, make_certs, unit_routers


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_certs(tmp_path_factory.mktemp("certs"))


@pytest.fixture(scope="module")
def routers(certs: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Unit]]:
    """The three unit routers as `python -m services.launcher.router` processes on free loopback ports."""
    with unit_routers(certs, tmp_path_factory.mktemp("routers")) as units:
        yield units
