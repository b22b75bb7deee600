"""Why the safety stage sees one sensor stale (issue #9): per-sensor ages of what safety sees, live.

Runs the demo graph (the same as `forksense demo`, recorder included unless --without-recorder) and
listens beside the safety stage: every Segmentation (capture stamp, arrival, batch size, partial flag,
stage stamps) and every SafetyCommand (state, reasons). From them it reconstructs, at each command, the
age of the latest segmentation of each sensor as safety judged it (command time - capture stamp), and
splits each sensor's worst ages into their parts:

- latency: capture -> segmentation arrival (ingest, preprocess, waiting for the model, inference);
- gap: time between two segmentations of the same sensor (how often inference served it).

It also prints the capture phase of each sensor (stamp modulo the scan period), the phase offset between
the two, and the inference service's pairing counters (paired / partial batches, missing per sensor).
Writes DIR/stale_analysis.json (all samples) and prints a report.
Run: .venv/bin/python bench/stale_analysis.py --duration 60 --out /tmp/stale
     .venv/bin/python bench/stale_analysis.py --analyse /tmp/stale/stale_analysis.json
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO_ROOT))

STALE_BIT = 1 << 1  # dbc.Reason.STALE_INPUT (checked against the DBC enum at run time)


def collect(duration_s: float, out: Path, without: frozenset[str]) -> dict:
    from forksense.can import dbc
    from node.runtime import Service
    from services.launcher.demo import LiveGraph
    from services.launcher.run import prepare_demo, shipped_model

    assert int(dbc.Reason.STALE_INPUT) == STALE_BIT
    setup = prepare_demo(out, shipped_model(), without=without)
    segs: list[dict] = []
    cmds: list[dict] = []
    stop = threading.Event()
    with LiveGraph(setup.sup, setup.settings) as live:
        svc = Service("cli", setup.settings).open()
        seg_sub = svc.subscriber("segmentation", depth=64)
        cmd_sub = svc.subscriber("safety_command", depth=1024)

        def pump() -> None:
            while not stop.is_set():
                got = False
                while (m := seg_sub.poll()) is not None:
                    got = True
                    h = m.header
                    segs.append(
                        {
                            "sensor": m.sensor,
                            "stamp_ns": h.stamp_ns,
                            "publish_ns": h.publish_ns,
                            "arrival_ns": time.time_ns(),
                            "batch_size": m.batch_size,
                            "partial": m.partial_batch,
                            "valid": h.valid,
                            "stages": {s.stage: [s.start_ns, s.end_ns] for s in h.stages},
                        }
                    )
                while (c := cmd_sub.poll()) is not None:
                    got = True
                    cmds.append(
                        {
                            "publish_ns": c.header.publish_ns,
                            "state": int(c.state),
                            "reason_bits": int(c.reason_bits),
                            "perception_age_ms": c.perception_age_ms,
                        }
                    )
                if not got:
                    time.sleep(0.005)

        thread = threading.Thread(target=pump, daemon=True)
        thread.start()
        try:
            time.sleep(duration_s)
        finally:
            stop.set()
            thread.join(timeout=5)
            health = {
                name: {"counters": dict(h.counters), "status": h.status}
                for name, h in live.monitor.obs.health.items()
            }
            svc.close()
    return {"segmentations": segs, "commands": cmds, "health": health, "period_ms": 400.0}


def ages_at_commands(segs: list[dict], cmds: list[dict], sensors: list[str]) -> dict[str, np.ndarray]:
    """Per sensor: age (ms) of its latest segmentation that had arrived by each command's publish time."""
    out = {}
    t_cmd = np.array([c["publish_ns"] for c in cmds], dtype=np.int64)
    for s in sensors:
        mine = sorted((x["arrival_ns"], x["stamp_ns"]) for x in segs if x["sensor"] == s)
        arr = np.array([a for a, _ in mine], dtype=np.int64)
        stamps = np.array([st for _, st in mine], dtype=np.int64)
        idx = np.searchsorted(arr, t_cmd, side="right") - 1
        age = np.full(t_cmd.shape, np.nan)
        ok = idx >= 0
        age[ok] = (t_cmd[ok] - stamps[idx[ok]]) / 1e6
        out[s] = age
    return out


def report(data: dict, bound_ms: float = 5000.0) -> str:
    segs, cmds = data["segmentations"], data["commands"]
    period = data.get("period_ms", 400.0)
    sensors = sorted({x["sensor"] for x in segs})
    lines = []
    if not segs or not cmds:
        return "no segmentations or commands seen"
    t0 = min(c["publish_ns"] for c in cmds)
    span_s = (max(c["publish_ns"] for c in cmds) - t0) / 1e9
    lines.append(f"{len(cmds)} safety commands over {span_s:.1f} s, {len(segs)} segmentations")
    lines.append("")
    lines.append(
        "| sensor | segs | per s | batch 1 | batch 2 | latency p50/p99/max ms | gap p50/p99/max ms |"
    )
    lines.append("|---|---:|---:|---:|---:|---|---|")
    phases = {}
    for s in sensors:
        mine = sorted((x for x in segs if x["sensor"] == s), key=lambda x: x["stamp_ns"])
        lat = np.array([(x["arrival_ns"] - x["stamp_ns"]) / 1e6 for x in mine])
        gap = np.diff([x["arrival_ns"] for x in mine]) / 1e6 if len(mine) > 1 else np.array([np.nan])
        b1 = sum(1 for x in mine if x["batch_size"] == 1)
        b2 = sum(1 for x in mine if x["batch_size"] == 2)
        phases[s] = np.array([x["stamp_ns"] % int(period * 1e6) for x in mine]) / 1e6

        def pct(a: np.ndarray) -> str:
            return f"{np.percentile(a, 50):.0f} / {np.percentile(a, 99):.0f} / {np.max(a):.0f}"

        lines.append(
            f"| {s} | {len(mine)} | {len(mine) / span_s:.2f} | {b1} | {b2} | {pct(lat)} | {pct(gap)} |"
        )
    lines.append("")
    for s in sensors:
        ph = phases[s]
        lines.append(
            f"capture phase of {s} (stamp mod {period:.0f} ms): {np.median(ph):.1f} ms "
            f"(spread {np.ptp(ph):.1f} ms)"
        )
    if len(sensors) == 2:
        a, b = (np.median(phases[s]) for s in sensors)
        off = (b - a) % period
        lines.append(
            f"phase offset {sensors[1]} - {sensors[0]}: {off:.1f} ms "
            f"(= {min(off, period - off):.1f} ms apart; the pairer pairs within tolerance_ms)"
        )
    lines.append("")
    ages = ages_at_commands(segs, cmds, sensors)
    stale_cmds = sum(1 for c in cmds if c["reason_bits"] & STALE_BIT)
    lines.append(
        f"commands with STALE_INPUT: {stale_cmds} of {len(cmds)} ({100 * stale_cmds / len(cmds):.1f} %)"
    )
    for s in sensors:
        a = ages[s][np.isfinite(ages[s])]
        over = np.count_nonzero(a > bound_ms)
        lines.append(
            f"age of {s} as safety sees it: p50 {np.percentile(a, 50):.0f} ms, "
            f"p99 {np.percentile(a, 99):.0f} ms, max {a.max():.0f} ms; "
            f"over {bound_ms:.0f} ms at {over} commands ({100 * over / len(a):.1f} %)"
        )
    # the worst episodes: for each sensor, the segmentation whose age ran over the bound, split into parts
    lines.append("")
    for s in sensors:
        mine = sorted((x for x in segs if x["sensor"] == s), key=lambda x: x["arrival_ns"])
        for prev, nxt in zip(mine, mine[1:], strict=False):
            worst = (nxt["arrival_ns"] - prev["stamp_ns"]) / 1e6  # age just before the next one arrives
            if worst > bound_ms:
                lat = (prev["arrival_ns"] - prev["stamp_ns"]) / 1e6
                gap = (nxt["arrival_ns"] - prev["arrival_ns"]) / 1e6
                other = [
                    x
                    for x in segs
                    if x["sensor"] != s and prev["arrival_ns"] < x["arrival_ns"] < nxt["arrival_ns"]
                ]
                lines.append(
                    f"  {s} stale at t={(nxt['arrival_ns'] - t0) / 1e9:6.1f} s: age reached {worst:.0f} ms"
                    f" = latency {lat:.0f} + gap {gap:.0f}; meanwhile {len(other)} segmentations"
                    " of the other sensor"
                )
    counters = data.get("health", {}).get("inference", {}).get("counters", {})
    pair = {k: v for k, v in sorted(counters.items()) if k.startswith("pair:")}
    lines.append("")
    lines.append(f"inference pairing counters: {json.dumps(pair)}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--out", type=Path, default=Path("out/stale"))
    p.add_argument("--without-recorder", action="store_true")
    p.add_argument("--bound-ms", type=float, default=5000.0, help="the safety profile's stale bound")
    p.add_argument("--analyse", type=Path, help="report on an earlier stale_analysis.json instead")
    args = p.parse_args(argv)
    if args.analyse:
        data = json.loads(args.analyse.read_text())
    else:
        without = frozenset({"recorder"}) if args.without_recorder else frozenset()
        data = collect(args.duration, args.out.resolve(), without)
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "stale_analysis.json").write_text(json.dumps(data))
    print(report(data, args.bound_ms))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
