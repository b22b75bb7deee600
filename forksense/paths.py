"""Where the repository's own files are: one definition each (deploy configs, the DBC, shipped models)."""

from __future__ import annotations

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
DEPLOY_DIR = REPO_ROOT / "deploy"
DBC_PATH = REPO_ROOT / "proto" / "forksense.dbc"
SHIPPED_MODELS_DIR = REPO_ROOT / "models" / "shipped"
ZENOH_CONFIG_DIR = DEPLOY_DIR / "zenoh"
