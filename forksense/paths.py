"""Where the repository's own files are: one definition each (deploy configs, the DBC, shipped models)."""

from __future__ import annotations

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
DEPLOY_DIR = REPO_ROOT / "deploy"
DBC_PATH = REPO_ROOT / "proto" / "forksense.dbc"
SHIPPED_MODELS_DIR = REPO_ROOT / "models" / "shipped"
ZENOH_CONFIG_DIR = DEPLOY_DIR / "zenoh"


def rerun_cli() -> Path | None:
    """The rerun executable that rerun-sdk ships (rerun_cli/rerun), None where rerun-sdk is not installed.

    Not the `rerun` script in the environment's bin: that is a Python wrapper that runs this binary as
    its child, and signalling the wrapper alone leaves the binary (a viewer, a server) running, orphaned.
    Found without importing rerun (the library never does)."""
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or not spec.submodule_search_locations:
        return None
    binary = Path(next(iter(spec.submodule_search_locations))) / "rerun"
    return binary if binary.is_file() else None
