"""Killed inference -> first restrictive SafetyCommand, in the running CPU demo graph (its own profile).

Starts the demo graph (every service its own process, the CPU safety profile, no recorder), waits until
the commands are clean of channel faults, SIGKILLs the inference process --kills times (the launcher
restarts it; the next kill waits until it is healthy again) and measures, from the kill, the first
SafetyCommand published with UPSTREAM_UNHEALTHY (the lost liveliness token) and the first one that is
STOP or FAULT. Also the largest gap between commands around each kill. Prints medians with the load.

    .venv/bin/python bench/bench_kill.py [--kills 5] [--out /tmp/fk_bench_kill]
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO_ROOT))

from forksense.can.dbc import Reason  # noqa: E402
from forksense.contracts.messages import SafetyCommand, SafetyState  # noqa: E402

CHANNEL = Reason.NO_INPUT | Reason.STALE_INPUT | Reason.INVALID_INPUT | Reason.SENSOR_UNCOVERED
RESTRICTIVE = (int(SafetyState.SAFETY_STATE_STOP), int(SafetyState.SAFETY_STATE_FAULT))


class Commands:
    """(publish_ns, state, reason bits) of every SafetyCommand the launcher's monitor sees."""

    def __init__(self) -> None:
        self.rows: list[tuple[int, int, int]] = []
        self.lock = threading.Lock()

    def __call__(self, msg: object) -> None:
        if isinstance(msg, SafetyCommand):
            with self.lock:
                self.rows.append((msg.header.publish_ns, msg.state, msg.reason_bits))

    def since(self, t_ns: int) -> list[tuple[int, int, int]]:
        with self.lock:
            return [r for r in self.rows if r[0] >= t_ns]


def wait(pred, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return False


def healthy(cmds: Commands) -> bool:
    """The last second of commands: none with a channel fault or an unhealthy upstream."""
    recent = cmds.since(time.time_ns() - 1_000_000_000)
    return len(recent) >= 10 and not any(b & (CHANNEL | Reason.UPSTREAM_UNHEALTHY) for _, _, b in recent)


def one_kill(live, cmds: Commands) -> dict:
    t_kill = time.time_ns()
    live.sup.kill("inference", signal.SIGKILL)
    wait(lambda: any(b & Reason.UPSTREAM_UNHEALTHY for _, _, b in cmds.since(t_kill)), 10.0)
    after = cmds.since(t_kill)
    unhealthy = next((t for t, _, b in after if b & Reason.UPSTREAM_UNHEALTHY), None)
    stop = next((t for t, s, _ in after if s in RESTRICTIVE), None)
    window = [t for t, _, _ in cmds.since(t_kill - 500_000_000) if t <= t_kill + 2_000_000_000]
    gap = float(np.diff(window).max() / 1e6) if len(window) > 1 else None
    return {
        "unhealthy_ms": None if unhealthy is None else (unhealthy - t_kill) / 1e6,
        "stop_ms": None if stop is None else (stop - t_kill) / 1e6,
        "max_gap_ms": gap,
    }


def main(argv: list[str] | None = None) -> int:
    from services.launcher.demo import LiveGraph
    from services.launcher.run import prepare_demo, shipped_model

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kills", type=int, default=5)
    p.add_argument("--out", type=Path, default=Path("/tmp/fk_bench_kill"))
    args = p.parse_args(argv)
    setup = prepare_demo(args.out, shipped_model(), without=frozenset({"recorder"}))
    cmds, results, loads = Commands(), [], []
    live = LiveGraph(setup.sup, setup.settings)
    try:
        with live:
            live.monitor.listeners.append(cmds)
            for i in range(args.kills):
                if not wait(lambda: healthy(cmds), 240.0):
                    print(f"kill {i}: the commands never became clean within 240 s: stopped")
                    break
                time.sleep(2.0)
                loads.append(os.getloadavg()[0])
                results.append(one_kill(live, cmds))
                print(f"kill {i}: {results[-1]}  load {loads[-1]:.1f}", flush=True)
    finally:
        setup.sup.stop()
    for key in ("unhealthy_ms", "stop_ms", "max_gap_ms"):
        v = [r[key] for r in results if r[key] is not None]
        if v:
            print(f"{key}: median {np.median(v):.0f}  max {max(v):.0f}  (n {len(v)} of {len(results)})")
    print(f"load {min(loads, default=0):.1f}-{max(loads, default=0):.1f}, {os.cpu_count()} cores")
    return 0 if results else 1


if __name__ == "__main__":
    sys.exit(main())
