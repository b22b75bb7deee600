"""Fixtures for the model tests (the synthetic yard itself is in models_synth.py)."""

from __future__ import annotations

import pytest
from models_synth import write_tiny_dataset


@pytest.fixture
def tiny_kitti(tmp_path):
    return write_tiny_dataset(tmp_path / "kitti")
