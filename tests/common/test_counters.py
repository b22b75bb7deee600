"""Health counters are declared as data with a kind (forksense/contracts/counters.py): the runtime sends
each counter's kind in Health, and every counter a service counts is declared in its area's table."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

from forksense.config import ServiceSettings
from forksense.contracts.counters import DROP, INFO, REJECT, RUNTIME, UNSPECIFIED, Counter, CounterTable
from node.runtime import Service

REPO = Path(__file__).resolve().parents[2]
AREAS = ("ingest", "preprocess", "inference", "safety", "vehicle", "recorder")
# modules whose own tallies the service copies into Health under a prefix
PREFIX = {"services/inference/pairing.py": "pair:", "services/recorder/sinks.py": "sink:"}


def test_templates_match_whole_parts_only():
    table = CounterTable(Counter("shed:{stream}", DROP), Counter("sink_paused", DROP), Counter("x_{s}", INFO))
    assert table.kind("shed:scan") == DROP and table.kind("sink_paused") == DROP
    assert table.kind("x_front") == INFO
    for name in ("shed", "shed:a:b", "sink_paused_more", "my_shed:scan", "x_"):
        assert table.kind(name) == UNSPECIFIED, name


def test_health_carries_each_counters_kind():
    svc = Service("x", ServiceSettings(), counters=CounterTable(Counter("lost", DROP), Counter("seen", INFO)))
    for name in ("lost", "seen", "malformed:scan", "nobody_declared_me"):
        svc.count(name)
    h = svc.health()
    assert dict(h.counter_kinds) == {
        "lost": DROP,
        "seen": INFO,
        "malformed:scan": REJECT,
        "nobody_declared_me": UNSPECIFIED,
    }


def counted_names(path: Path) -> list[tuple[int, str]]:
    """Counter names a module counts: `.count("...")` and `counters["..."]`, f-string fields as {x};
    names that are wholly computed (`count(reason)`, f"{reason}:{sensor}") are left to the tests of
    those modules."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        arg = None
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "count":
            arg = node.args[0] if node.args else None
        elif isinstance(node, ast.Subscript) and isinstance(node.value, ast.Attribute):
            arg = node.slice if node.value.attr == "counters" else None
        if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
            out.append((node.lineno, arg.value))
        elif isinstance(arg, ast.JoinedStr) and isinstance(arg.values[0], ast.Constant):
            parts = [v.value if isinstance(v, ast.Constant) else "x" for v in arg.values]
            out.append((node.lineno, "".join(str(p) for p in parts)))
    return out


@pytest.mark.parametrize("area", AREAS)
def test_every_counter_a_service_counts_is_declared(area):
    table = RUNTIME + importlib.import_module(f"services.{area}.counters").COUNTERS
    undeclared = []
    for path in sorted((REPO / "services" / area).rglob("*.py")):
        prefix = PREFIX.get(path.relative_to(REPO).as_posix(), "")
        for line, name in counted_names(path):
            if name in {p + "x" for p in PREFIX.values()}:
                continue  # where the service copies those modules' tallies in
            if table.kind(prefix + name) == UNSPECIFIED:
                undeclared.append(f"{path.relative_to(REPO)}:{line}: {prefix + name}")
    assert not undeclared, "counters without a declared kind:\n" + "\n".join(undeclared)


def test_the_runtime_declares_its_own():
    names = [n for p in sorted((REPO / "node").glob("*.py")) for _, n in counted_names(p)]
    assert names and not [n for n in names if RUNTIME.kind(n) == UNSPECIFIED]


def test_a_name_is_declared_once():
    with pytest.raises(ValueError, match="counter declared twice: deadline_miss"):
        CounterTable(Counter("deadline_miss", INFO, "a"), Counter("deadline_miss", DROP, "b"))
    with pytest.raises(ValueError, match="declared twice"):
        CounterTable(Counter("x", DROP, "a")) + CounterTable(Counter("x", DROP, "a"))
