"""Shared pytest fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
SHARED_OUSTER = REPO_ROOT.parent / "shared" / "data" / "ouster"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data/ouster (genuine Ouster recordings, never copied into the repo), or skip."""
    if not SHARED_OUSTER.is_dir():
        pytest.skip("../shared/data/ouster not found: genuine Ouster recordings are needed for this test")
    return SHARED_OUSTER
