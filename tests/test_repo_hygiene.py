"""The repository stands on its own: nothing in it points at documents outside it.

A user's clone has only the repository, so code, tests, data files and docs cite the project's own
docs/ and never a document beside the checkout. The one outside path allowed is the genuine-recordings
folder `../shared/data/`, which tests read and skip without.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHECKED = (
    "services",
    "forksense",
    "node",
    "models",
    "tests",
    "docs",
    "bench",
    "deploy",
    "proto",
    "README.md",
    "pyproject.toml",
    "compose.yaml",
    "dev",
    ".ci",
)
SKIPPED_DIRS = {"__pycache__", ".pytest_cache", ".ruff_cache", ".mypy_cache"}
# Spelled in pieces so that this file does not match itself.
_SHARED = "shared" + "/"
_HOUSE = "HOUSE" + "_STYLE"
_DOCS = "|".join(("DESIGN", "REFERENCE", _HOUSE))
OUTSIDE_PATH = re.compile(rf"(?:\.\./)?{_SHARED}(?!data/)|(?<!\.\./){_SHARED}(?=data/)")
OUTSIDE_DOC = re.compile(rf"\b(?:{_DOCS})(?:\.md\b|\s+sections?\b|:)|\b" + _HOUSE + r"\b")


def violations(text: str) -> list[str]:
    """Each offending match in `text`: a path into the shared folder other than ../shared/data/, or a
    mention of one of the documents kept there."""
    return [m.group(0) for m in OUTSIDE_PATH.finditer(text)] + [
        m.group(0) for m in OUTSIDE_DOC.finditer(text)
    ]


def text_files() -> list[Path]:
    files: list[Path] = []
    for name in CHECKED:
        top = ROOT / name
        candidates = [top] if top.is_file() else sorted(p for p in top.rglob("*") if p.is_file())
        files += [p for p in candidates if not SKIPPED_DIRS.intersection(p.relative_to(ROOT).parts)]
    return files


def _read_text(path: Path) -> str | None:
    data = path.read_bytes()
    if b"\0" in data[:8192]:
        return None  # binary (model weights, images)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


@pytest.mark.parametrize(
    "text",
    [
        "see " + "DESIGN" + ".md section 2",
        "(" + "REFERENCE" + " section 7)",
        "REFERENCE" + ": 0.58",
        _HOUSE + ".md",
        "/work/" + _SHARED + "notes.txt",
        "../" + _SHARED + "DESIGN" + ".md",
        "/work/" + _SHARED + "data/ouster",
    ],
)
def test_the_check_catches_outside_references(text: str) -> None:
    assert violations(text), text


@pytest.mark.parametrize(
    "text",
    [
        "../" + _SHARED + "data/ouster/",
        "REPO.parent / 'shared' / 'data'",
        "docs/design.md",
        "DESIGN_TABLE = [",
        "shared-memory pool",
        "shared pages",
    ],
)
def test_the_check_lets_data_paths_and_own_docs_through(text: str) -> None:
    assert not violations(text), text


def test_no_file_points_outside_the_repository() -> None:
    found = []
    files = text_files()
    assert len(files) > 100, "the walk found too few files: wrong root?"
    for path in files:
        text = _read_text(path)
        if text is None:
            continue
        for lineno, line in enumerate(text.splitlines(), 1):
            found += [f"{path.relative_to(ROOT)}:{lineno}: {v}" for v in violations(line)]
    assert not found, "references outside the repository (point to docs/ instead):\n" + "\n".join(found)
