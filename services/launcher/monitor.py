"""What the launcher sees of a running graph: Health of every service, the safety commands, the pose.

Feeds the live status view (`forksense top`, `forksense demo`) and the demo's summary.json. Opened only
after every process is spawned. The reduction of what was seen into summary.json is pure (`summarise`).
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from forksense.contracts import topics
from forksense.contracts.counters import LOSSES, UNSPECIFIED, kind_name
from forksense.contracts.messages import Health, SafetyCommand, SafetyState
from node.runtime import Service
from services.launcher.reactions import CommandSample, PoseSample

OWN_SESSIONS = ("launcher", "cli")
STATE_NAMES = {v: SafetyState.Name(v).removeprefix("SAFETY_STATE_") for v in SafetyState.values()}


@dataclass
class Observed:
    """Everything the monitor kept; plain data so that `summarise` can be tested without Zenoh."""

    t0_ns: int = field(default_factory=time.time_ns)
    health: dict[str, Health] = field(default_factory=dict)
    health_at: dict[str, float] = field(default_factory=dict)
    commands: int = 0
    last_command: SafetyCommand | None = None
    events: list[dict] = field(default_factory=list)
    stage_ms: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    end_to_end_ms: list[float] = field(default_factory=list)
    seen_stamps: set[int] = field(default_factory=set)
    speed_mps: float = 0.0
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    poses: list[PoseSample] = field(default_factory=list)  # the simulated truck's run (reactions.py)
    states: list[CommandSample] = field(default_factory=list)  # every command's state, in order

    def command(self, cmd: SafetyCommand, reason_names: dict[int, str]) -> None:
        self.commands += 1
        self.states.append(
            CommandSample(cmd.header.publish_ns, cmd.state, reasons(cmd.reason_bits, reason_names))
        )
        prev = self.last_command
        if prev is None or prev.state != cmd.state:
            self.events.append(
                {
                    "t_s": round((cmd.header.publish_ns - self.t0_ns) / 1e9, 3),
                    "state": STATE_NAMES.get(cmd.state, str(cmd.state)),
                    "reason": reasons(cmd.reason_bits, reason_names),
                }
            )
        self.last_command = cmd
        self._latency(cmd)

    def _latency(self, cmd: SafetyCommand) -> None:
        """Per-stage and capture-to-command latency, once per perception result."""
        h = cmd.header
        # a command without a perception parent carries only its own "safety" stage: no latency sample
        if len(h.stages) < 2 or h.stamp_ns <= 0 or h.stamp_ns in self.seen_stamps:
            return
        self.seen_stamps.add(h.stamp_ns)
        for s in h.stages:
            self.stage_ms[s.stage].append((s.end_ns - s.start_ns) / 1e6)
        self.end_to_end_ms.append((h.stages[-1].end_ns - h.stamp_ns) / 1e6)


def reasons(bits: int, names: dict[int, str]) -> str:
    hit = [name for bit, name in sorted(names.items()) if bits & bit]
    return "|".join(hit) if hit else "none"


def percentiles(values: list[float]) -> dict[str, float]:
    if not values:
        return {"p50": None, "p99": None, "n": 0}
    a = np.asarray(values)
    return {
        "p50": round(float(np.percentile(a, 50)), 2),
        "p99": round(float(np.percentile(a, 99)), 2),
        "n": len(a),
    }


def _output_count(h: Health, stream_name: str) -> int:
    s = topics.stream(stream_name)
    return sum(o.received for o in h.outputs if s.pattern().match(o.key))


def losses(h: Health) -> dict[str, int]:
    """The counters of a Health that count losses (kind drop or reject, or undeclared), by name; the
    kind comes with the Health (counter_kinds), whatever the name says."""
    return {k: v for k, v in h.counters.items() if h.counter_kinds.get(k, UNSPECIFIED) in LOSSES}


def summarise(obs: Observed, sensors: list[str], can_frames_sent: int, model: str) -> dict:
    frames_in = {}
    for sensor in sensors:
        h = obs.health.get(f"ingest_{sensor}")
        frames_in[sensor] = _output_count(h, "scan") if h else 0
    inference = obs.health.get("inference")
    drops: dict[str, int] = defaultdict(int)
    for h in obs.health.values():
        if h.service in OWN_SESSIONS:
            continue  # the launcher's own monitor skips on purpose
        for i in h.inputs:
            hit = topics.match(i.key.replace("*", "x"))
            name = hit[0].name if hit else i.key
            drops[name] += i.dropped + i.errors
        for k, v in losses(h).items():
            drops[f"{h.service}:{k}"] += v
    return {
        "frames_in": frames_in,
        "frames_segmented": _output_count(inference, "segmentation") if inference else 0,
        "can_frames_sent": can_frames_sent,
        "safety_commands_seen": obs.commands,
        "latency_ms": {k: percentiles(v) for k, v in sorted(obs.stage_ms.items())},
        "end_to_end_ms": percentiles(obs.end_to_end_ms),
        "drops": dict(sorted(drops.items())),
        "safety_events": obs.events,
        "model": model,
        "services": {
            name: {
                "ok": h.ok,
                "status": h.status,
                "rss_mb": round(h.rss_bytes / 2**20, 1),
                "stage_ms": {"p50": round(h.stage_p50_ms, 2), "p99": round(h.stage_p99_ms, 2)},
                "counters": dict(h.counters),
                "counter_kinds": {k: kind_name(h.counter_kinds.get(k, UNSPECIFIED)) for k in h.counters},
            }
            for name, h in sorted(obs.health.items())
            if name not in OWN_SESSIONS  # the launcher's own monitor is not a service of the graph
        },
    }


class Monitor:
    """A Zenoh session of the launcher's own; polled from the launcher's main loop."""

    def __init__(self, svc: Service, reason_names: dict[int, str]) -> None:
        self.svc = svc
        self.obs = Observed()
        self.reason_names = reason_names
        self.listeners: list = []  # called with each SafetyCommand / sim pose (tests/system, bench/)
        self._health = svc.subscriber("health", depth=64)
        self._commands = svc.subscriber("safety_command", depth=256)
        self._pose = svc.subscriber("sim_pose", depth=64)  # 50 Hz, polled every 20-100 ms: keep them all

    def poll(self) -> None:
        while (h := self._health.poll()) is not None:
            self.obs.health[h.service] = h
            self.obs.health_at[h.service] = time.monotonic()
        while (c := self._commands.poll()) is not None:
            self.obs.command(c, self.reason_names)
            for fn in self.listeners:
                fn(c)
        while (p := self._pose.poll()) is not None:
            self.obs.speed_mps, self.obs.pose = p.speed_mps, (p.x_m, p.y_m, p.yaw_rad)
            self.obs.poses.append(
                PoseSample(p.header.stamp_ns, p.x_m, p.y_m, p.yaw_rad, p.speed_mps, p.steering_angle_rad)
            )
            for fn in self.listeners:
                fn(p)

    def wait_stopped(self, names: list[str], timeout_s: float) -> bool:
        """After the graph was stopped: poll until every one of `names` that has sent Health has sent its
        final one (status "stopped"), or `timeout_s` passed. True if all of them did."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.poll()
            waiting = [n for n in names if n in self.obs.health and self.obs.health[n].status != "stopped"]
            if not waiting or time.monotonic() >= deadline:
                return not waiting
            time.sleep(0.02)
