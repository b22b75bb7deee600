"""Health counters declared as data: each name (a template such as `shed:{stream}`) has a kind.

A service declares its counters once (a `CounterTable`); the node runtime sends each counter's kind in
Health (`counter_kinds`), and `forksense top` and summary.json read the kind, never the name:

- DROP: a message or frame lost (not processed, not recorded): `shed:{stream}`, `sink_paused`.
- REJECT: an input refused as bad: `malformed:{stream}`, a failed E2E check.
- INFO: an event or a tally, nothing lost: `received:{stream}`, `invalid:{stream}` (recorded anyway).

A name matches a template exactly, each `{field}` standing for one part without `:`. A counter no
table declares has kind UNSPECIFIED, which readers count as a drop: an unknown loss is shown, not hidden.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterable
from dataclasses import dataclass

from forksense.contracts.messages import CounterKind

DROP: int = CounterKind.Value("COUNTER_KIND_DROP")
REJECT: int = CounterKind.Value("COUNTER_KIND_REJECT")
INFO: int = CounterKind.Value("COUNTER_KIND_INFO")
UNSPECIFIED: int = CounterKind.Value("COUNTER_KIND_UNSPECIFIED")
LOSSES = frozenset({DROP, REJECT, UNSPECIFIED})  # what summary.json's "drops" and top's column add up


def kind_name(kind: int) -> str:
    """'drop', 'reject', 'info' or 'unspecified'."""
    name: str = CounterKind.Name(kind)
    return name.removeprefix("COUNTER_KIND_").lower()


@dataclass(frozen=True)
class Counter:
    name: str  # a name or a template: "sink_paused", "shed:{stream}", "pair:overdue_{sensor}"
    kind: int  # DROP, REJECT or INFO
    what: str = ""

    @functools.cached_property
    def pattern(self) -> re.Pattern[str]:
        regex = re.sub(r"\\\{[a-z0-9_]+\\\}", "[^:]+", re.escape(self.name))
        return re.compile(f"^{regex}$")


class CounterTable:
    """The counters of one service (with the node runtime's own): name -> kind."""

    def __init__(self, *counters: Counter | Iterable[Counter]) -> None:
        self.counters: tuple[Counter, ...] = tuple(
            c for item in counters for c in ((item,) if isinstance(item, Counter) else item)
        )
        names = [c.name for c in self.counters]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:  # one name, one kind: a second entry would make the kind depend on the order
            raise ValueError(f"counter declared twice: {', '.join(twice)}")
        self._exact = {c.name: c.kind for c in self.counters if "{" not in c.name}
        self._templates = [c for c in self.counters if "{" in c.name]
        self._seen: dict[str, int] = {}  # name -> kind, as asked (a service has a few dozen names)

    def __add__(self, other: CounterTable) -> CounterTable:
        return CounterTable(self.counters, other.counters)

    def declared(self, name: str) -> bool:
        return self.kind(name) != UNSPECIFIED

    def kind(self, name: str) -> int:
        """The declared kind of a counter name, UNSPECIFIED if no entry matches it."""
        kind = self._seen.get(name)
        if kind is None:
            kind = self._exact.get(name)
            if kind is None:
                kind = next((c.kind for c in self._templates if c.pattern.match(name)), UNSPECIFIED)
            self._seen[name] = kind
        return kind


# The node runtime's own counters (node/pubsub.py, node/service.py), part of every service's table.
RUNTIME = CounterTable(
    Counter("malformed:{stream}", REJECT, "a payload that does not decode as its stream's message"),
    Counter("receive_error:{stream}", DROP, "a sample the subscriber's feeder could not receive"),
    Counter("unknown_key:{stream}", REJECT, "a tapped key that no stream of the table matches"),
    Counter("shm_fallback:{stream}", INFO, "a large payload sent as bytes: the shared-memory pool was full"),
)
