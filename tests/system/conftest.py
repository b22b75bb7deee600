"""Fixtures of the system tests: a model to run, and the demo graph started as real processes.

The graph runs under the launcher's Supervisor on a free loopback port (services.launcher.run.prepare_demo)
and is watched through services.launcher.demo.LiveGraph; every process is stopped in a finally block.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

from forksense.can.dbc import Reason
from forksense.contracts.messages import SafetyCommand, SafetyState

REPO_ROOT = Path(__file__).resolve().parents[2]
INTRUDER = "intruder"  # header.source of messages the tests inject
PERCEPTION_BAD = Reason.NO_INPUT | Reason.STALE_INPUT | Reason.INVALID_INPUT | Reason.SENSOR_UNCOVERED


@pytest.fixture(scope="session")
def demo_model() -> Path:
    """$FORKSENSE_TEST_MODEL, else the shipped model, else skip."""
    from services.launcher.run import shipped_model

    env = os.environ.get("FORKSENSE_TEST_MODEL")
    model = Path(env) if env else shipped_model()
    if model is None or not model.is_file():
        pytest.skip(
            "no model: models/shipped/*.onnx is missing and $FORKSENSE_TEST_MODEL is not set "
            "(the system tests run the whole graph with a real model)"
        )
    return model


def safety_watchdog() -> dict:
    """The watchdog section of the demo graph's safety config (its stale bound is read, never assumed)."""
    graph = yaml.safe_load((REPO_ROOT / "deploy/graphs/demo.yaml").read_text())
    spec = next(s for s in graph["services"] if s["name"] == "safety")
    cfg = yaml.safe_load((REPO_ROOT / spec["config"]).read_text())
    return cfg["policy"]["watchdog"]


def stale_bound_ms(**overrides: float) -> float:
    from services.safety.config import WatchdogSettings

    return WatchdogSettings(**{**safety_watchdog(), **overrides}).stale_bound_ms


@dataclass
class Trace:
    """Every SafetyCommand and sim pose the launcher's monitor saw, with its own publish stamps."""

    # publish, state, reason bits, stamp (the oldest perception input's capture stamp)
    commands: list[tuple[int, int, int, int]] = field(default_factory=list, repr=False)
    poses: list[tuple[int, float, bool]] = field(default_factory=list, repr=False)  # publish, speed, crc_ok
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def __call__(self, msg) -> None:
        if msg.header.source == INTRUDER:
            return  # injected by test_malformed, not the graph's own
        with self.lock:
            if isinstance(msg, SafetyCommand):
                h = msg.header
                self.commands.append((h.publish_ns, msg.state, msg.reason_bits, h.stamp_ns))
            else:
                self.poses.append((msg.header.publish_ns, msg.speed_mps, msg.crc_ok))

    def since(self, t_ns: int) -> list[tuple[int, int, int, int]]:
        with self.lock:
            return [c for c in self.commands if c[0] >= t_ns]

    def poses_since(self, t_ns: int) -> list[tuple[int, float, bool]]:
        with self.lock:
            return [p for p in self.poses if p[0] >= t_ns]

    def fresh_for(self, duration_ms: float, now_ns: int, max_age_ms: float = float("inf")) -> bool:
        """The last duration_ms of commands all had fresh perception of both sensors, none of it older
        than max_age_ms (the oldest input's capture stamp travels in every command)."""
        recent = self.since(now_ns - int(duration_ms * 1e6))
        return len(recent) >= duration_ms / 40 and all(
            not (c[2] & PERCEPTION_BAD) and (c[0] - c[3]) / 1e6 <= max_age_ms for c in recent
        )


def state_name(state: int) -> str:
    return SafetyState.Name(state).removeprefix("SAFETY_STATE_")


@contextmanager
def running_graph(out: Path, model: Path, **kwargs) -> Iterator[tuple]:
    """(LiveGraph, Trace) of the demo graph; everything is stopped on the way out."""
    from services.launcher.demo import LiveGraph
    from services.launcher.run import prepare_demo

    setup = prepare_demo(out, model, **kwargs)
    trace = Trace()
    live = LiveGraph(setup.sup, setup.settings)
    try:
        with live:
            live.monitor.listeners.append(trace)
            yield live, trace
    finally:
        setup.sup.stop()  # idempotent: nothing is left running even if __enter__ failed half way
