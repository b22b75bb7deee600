"""Reaction of the running CPU demo to persons stepping into the truck's path, and its CAN timing.

Runs `forksense demo` (every service its own process, closed loop with the simulated truck, the default
scenario's persons pacing across the lane) --runs times for --duration seconds, optionally with
--extra-load busy processes beside it (each spins one core at normal priority, as other software on the
unit would), and aggregates what each run's summary.json says (services/launcher/reactions.py):

- reactions: each scripted person entering the person stop field; capture-to-STOP from the capture of
  the first scan after it to the first STOP command (0 when a STOP was already in force);
- the truck's top speed and distance, the SafetyCommand period on the bus (can.log) and deadline misses.

Prints medians and p99 over all runs with the load average. Numbers are from whatever machine runs it;
on the shared 2-core box they measure contention as much as the pipeline.

    .venv/bin/python bench/bench_reaction.py [--duration 150] [--runs 2] [--extra-load 0]
        [--scenario deploy/scenarios/default.yaml] [--out /tmp/fk_bench_reaction]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent


def spin() -> None:
    while True:
        pass


def one_run(out: Path, args: argparse.Namespace) -> dict:
    argv = [sys.executable, "-m", "services.cli", "demo", "--no-live", "--duration", str(args.duration)]
    argv += ["--out", str(out), "--scenario", args.scenario]
    load_before = os.getloadavg()[0]
    spinners = [mp.Process(target=spin, daemon=True) for _ in range(args.extra_load)]
    for p in spinners:
        p.start()
    try:
        proc = subprocess.run(
            argv, cwd=REPO_ROOT, capture_output=True, text=True, timeout=args.duration + 240
        )
    finally:
        for p in spinners:
            p.kill()
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else {}
    summary["_rc"], summary["_load"] = proc.returncode, (load_before, os.getloadavg()[0])
    return summary


def pct(values: list[float]) -> str:
    if not values:
        return "none"
    a = np.asarray(values)
    return f"p50 {np.percentile(a, 50):.0f}  p99 {np.percentile(a, 99):.0f}  max {a.max():.0f}  (n {len(a)})"


def report(runs: list[dict]) -> str:
    entries = [r for s in runs for r in s.get("reactions", [])]
    timed = [r for r in entries if r["capture_to_stop_ms"] is not None]
    new = [float(r["capture_to_stop_ms"]) for r in timed if not r["stopped_before"]]
    in_force = sum(r["stopped_before"] for r in entries)
    loads = ", ".join(f"{a:.1f}/{b:.1f}" for a, b in (s["_load"] for s in runs))
    lines = [
        f"runs {len(runs)}: exit codes {[s['_rc'] for s in runs]}, load (before/after) {loads}",
        f"intrusions {len(entries)}: new STOP {len(new)}, STOP in force {in_force}, "
        f"no STOP {len(entries) - len(timed)}",
        f"capture-to-STOP ms, new STOPs: {pct(new)}",
        f"capture-to-STOP ms, all (0 = in force): {pct([float(r['capture_to_stop_ms']) for r in timed])}",
    ]
    for i, s in enumerate(runs):
        v, c = s.get("vehicle", {}), s.get("can_period_ms", {})
        lines.append(
            f"run {i}: top speed {v.get('max_speed_mps')} m/s, {v.get('distance_m')} m; CAN period p50 "
            f"{c.get('p50')} p99 {c.get('p99')} max {c.get('max')} ms; deadline misses "
            f"{s.get('deadline_misses')}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="deploy/scenarios/default.yaml")
    p.add_argument("--duration", type=float, default=150.0, help="seconds per run (default 150)")
    p.add_argument("--runs", type=int, default=2)
    p.add_argument("--extra-load", type=int, default=0, metavar="N", help="busy processes beside the demo")
    p.add_argument("--out", type=Path, default=Path("/tmp/fk_bench_reaction"))
    args = p.parse_args(argv)
    runs = [one_run(args.out / f"run{i}", args) for i in range(args.runs)]
    text = report(runs)
    print(text)
    (args.out / "report.txt").write_text(text + "\n")
    return 0 if all(s["_rc"] == 0 for s in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
