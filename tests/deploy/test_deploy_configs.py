"""Every shipped service config validates against the CONFIG_MODEL its service module declares.

The launcher checks a graph's configs the same way (services/launcher/graph.py) before it starts anything,
so a config that drifts from its model fails here first.
"""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path

import pytest

from forksense.config import load
from forksense.paths import REPO_ROOT

CONFIG_DIR = REPO_ROOT / "deploy" / "config"
MODULES = {  # config file prefix -> service module
    "ingest": "services.ingest.service",
    "preprocess": "services.preprocess.service",
    "safety": "services.safety.service",
    "vehicle": "services.vehicle.service",
    "recorder": "services.recorder.service",
    "inference": "services.inference.service",
}


def _module_of(path: Path) -> str | None:
    return MODULES.get(path.stem.split("_")[0])


SERVICE_CONFIGS = sorted(p for p in CONFIG_DIR.glob("*.yaml") if _module_of(p))


@pytest.mark.parametrize("path", SERVICE_CONFIGS, ids=lambda p: p.name)
def test_shipped_config_validates_against_the_module_config_model(path):
    module = importlib.import_module(_module_of(path))
    model = module.CONFIG_MODEL
    assert load(model, path) is not None
    assert list(inspect.signature(module.main).parameters) == ["argv"]


def test_every_service_module_is_covered():
    # the two shared data files: sensor mounts and the truck's self mask (self_mask.yaml)
    assert {p.stem.split("_")[0] for p in CONFIG_DIR.glob("*.yaml")} - set(MODULES) == {"mounts", "self"}
