"""Recorder impact on the pipeline: capture-to-command latency with and without the rerun recorder.

Alternates runs of the demo graph in one session (--pairs pairs of --duration seconds each), so that the
load of the shared machine falls on both arms alike: by default in ABBA order (with, without, without,
with, ...), which also cancels a steady drift over the session (caches warming up, other jobs ending);
--order alternate gives with, without, with, without. Each run
listens to the SafetyCommand stream and keeps one sample per perception result (as the demo's
summary.json does: capture-to-command and each stage's own time), dropping the first --warmup seconds
after the first sample (model load, numba and cache warm-up). The recorder's own CPU share (process CPU
time over the run) is read with psutil before the graph stops. Prints per-run medians and, per arm,
p50 / p99 of the pooled samples and the ratio of medians with / without (target <= 1.05), and the CPU
priority the recorder ran at (the nice value of its scheduling autogroup, services/recorder/priority.py);
writes the table to OUT/recorder_impact.md.

--mode toggle (the default) runs the graph once and switches the recorder itself on and off every
--segment seconds in ABBA order (Supervisor.hold / release), keeping the samples of each segment after
--settle seconds (the recorder's start and its final flush): both arms then share one pipeline instance,
its start-up phase and its sensors' timing, which between separate runs differed more than the effect
(run medians 371..733 ms). --mode runs gives the separate-runs design.

    .venv/bin/python bench/bench_recorder_impact.py [--mode toggle] [--pairs 4] [--segment 45] [--settle 10]
    .venv/bin/python bench/bench_recorder_impact.py --mode runs [--pairs 2] [--duration 60] [--warmup 10]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO_ROOT))

TARGET_RATIO = 1.05
STAGES = ("ingest", "preprocess", "inference", "safety")


class LatencyTap:
    """Monitor listener: (publish time, capture-to-command, stage times) once per perception result."""

    def __init__(self) -> None:
        from forksense.contracts.messages import SafetyCommand

        self.kind = SafetyCommand
        self.seen: set[int] = set()
        self.samples: list[tuple[int, float, dict[str, float]]] = []

    def __call__(self, msg) -> None:
        if not isinstance(msg, self.kind):
            return
        h = msg.header
        if len(h.stages) < 2 or h.stamp_ns <= 0 or h.stamp_ns in self.seen:
            return  # no perception parent, or a result already counted
        self.seen.add(h.stamp_ns)
        stages = {s.stage: (s.end_ns - s.start_ns) / 1e6 for s in h.stages}
        self.samples.append((h.publish_ns, (h.stages[-1].end_ns - h.stamp_ns) / 1e6, stages))

    def after_warmup(self, warmup_s: float) -> list[tuple[float, dict[str, float]]]:
        if not self.samples:
            return []
        t0 = self.samples[0][0]
        return [(e2e, st) for t, e2e, st in self.samples if (t - t0) / 1e9 >= warmup_s]


def cpu_s(popen) -> float:
    import psutil

    try:
        p = psutil.Process(popen.pid)
        return sum(sum(q.cpu_times()[:2]) for q in [p, *p.children(recursive=True)])
    except (psutil.NoSuchProcess, psutil.AccessDenied):
        return float("nan")


def one_run(index: int, recorder: bool, args, model: Path) -> dict:
    from services.launcher.demo import LiveGraph
    from services.launcher.run import prepare_demo

    out = (args.out / f"run{index}_{'with' if recorder else 'without'}").resolve()
    setup = prepare_demo(
        out, model, args.scenario, without=frozenset() if recorder else frozenset({"recorder"})
    )
    tap = LatencyTap()
    load0 = os.getloadavg()[0]
    with LiveGraph(setup.sup, setup.settings) as live:
        live.monitor.listeners.append(tap)
        t0 = time.monotonic()
        time.sleep(args.duration)
        wall_s = time.monotonic() - t0
        cpu = {st.spec.name: cpu_s(st.popen) for st in live.sup.states if st.alive}
        nice = {st.spec.name: autogroup_nice(st.popen.pid) for st in live.sup.states if st.alive}
    share = {k: v / wall_s for k, v in cpu.items()}  # of one core, start-up included
    load = (load0, os.getloadavg()[0])
    run = record(recorder, tap.after_warmup(args.warmup), share, load, nice.get("recorder"))
    (out / "impact.json").write_text(json.dumps(run) + "\n")
    return run


def record(recorder: bool, samples, cpu_share: dict, load1: tuple, nice: int | None) -> dict:
    """One run's or segment's result, as impact.json / segmentN.json hold it."""
    return {
        "recorder": recorder,
        "e2e_ms": [e for e, _ in samples],
        "stage_ms": {k: [st[k] for _, st in samples if k in st] for k in STAGES},
        "cpu_share": cpu_share,
        "load1": load1,
        "recorder_autogroup_nice": nice,
    }


def toggle_run(args, model: Path) -> list[dict]:
    """One graph; the recorder held and released per segment. Returns one run-like dict per segment."""
    from services.launcher.demo import LiveGraph
    from services.launcher.run import prepare_demo

    out = (args.out / "toggle").resolve()
    setup = prepare_demo(out, model, args.scenario)
    tap, segments = LatencyTap(), []
    with LiveGraph(setup.sup, setup.settings) as live:
        live.monitor.listeners.append(tap)
        if not live.wait_for(lambda: tap.samples, timeout_s=120):
            raise SystemExit("bench_recorder_impact: no safety command with a perception result in 120 s")
        time.sleep(args.warmup)
        for i, recorder in enumerate(order(args.pairs, args.order, args.start_without)):
            st = live.sup.state("recorder")
            if recorder and st.held:
                live.sup.release("recorder")
            elif not recorder and not st.held:
                live.sup.hold("recorder")
            t0_ns, load0, cpu0 = time.time_ns(), os.getloadavg()[0], cpu_s(st.popen) if st.alive else 0.0
            time.sleep(args.segment)
            t1_ns, load1 = time.time_ns(), os.getloadavg()[0]
            cpu1 = cpu_s(st.popen) if recorder and st.alive else 0.0
            nice = autogroup_nice(st.popen.pid) if recorder and st.alive else None
            segments.append(
                (recorder, t0_ns + int(args.settle * 1e9), t1_ns, (load0, load1), cpu1 - cpu0, nice)
            )
            n = sum(1 for t, _, _ in tap.samples if segments[-1][1] <= t <= t1_ns)
            print(f"segment {i} ({'with' if recorder else 'without'}): n={n}", flush=True)
    runs = []
    for i, (recorder, a_ns, b_ns, load1, cpu, nice) in enumerate(segments):
        kept = [(e2e, st) for t, e2e, st in tap.samples if a_ns <= t <= b_ns]
        # the recorder's share over the whole segment, its start included
        run = record(recorder, kept, {"recorder": cpu / args.segment} if recorder else {}, load1, nice)
        (out / f"segment{i}.json").write_text(json.dumps(run) + "\n")
        runs.append(run)
    return runs


def autogroup_nice(pid: int) -> int | None:
    from services.recorder.priority import autogroup_nice as nice

    return nice(pid)


def order(n_pairs: int, how: str, start_without: bool) -> list[bool]:
    """Recorder on (True) / off per run: ABBA (on, off, off, on, ...) or alternating (on, off, on, ...)."""
    first = [not start_without, start_without]
    if how == "alternate":
        return first * n_pairs
    return [x for i in range(n_pairs) for x in (first if i % 2 == 0 else first[::-1])]


def p(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def arm(runs: list[dict], recorder: bool) -> dict[str, list[float]]:
    pooled: dict[str, list[float]] = defaultdict(list)
    for r in runs:
        if r["recorder"] == recorder:
            pooled["capture to command"] += r["e2e_ms"]
            for k, v in r["stage_ms"].items():
                pooled[k] += v
    return pooled


def pair_bootstrap(runs: list[dict], draws: int = 2000, seed: int = 0) -> tuple[float, float]:
    """2.5 and 97.5 percentiles of the pooled-median ratio when whole pairs (with + without, adjacent
    runs or segments) are drawn with replacement: samples within a segment are correlated, pairs less."""
    rng = np.random.default_rng(seed)
    pairs = [(a, b) if a["recorder"] else (b, a) for a, b in zip(runs[::2], runs[1::2], strict=False)]
    ratios = []
    for _ in range(draws):
        pick = rng.integers(0, len(pairs), len(pairs))
        with_ = np.concatenate([pairs[i][0]["e2e_ms"] for i in pick])
        without = np.concatenate([pairs[i][1]["e2e_ms"] for i in pick])
        if len(with_) and len(without):
            ratios.append(np.median(with_) / np.median(without))
    lo, hi = np.percentile(ratios, [2.5, 97.5]) if ratios else (float("nan"), float("nan"))
    return float(lo), float(hi)


def report(runs: list[dict], args) -> str:
    if args.mode == "toggle":
        design = (
            f"one graph, the recorder switched on/off in {len(runs)} segments x {args.segment:.0f} s "
            f"({args.order}; first {args.settle:.0f} s of each dropped)"
        )
    else:
        design = f"{len(runs)} separate runs x {args.duration:.0f} s (first {args.warmup:.0f} s dropped)"
    lines = [
        f"recorder impact: {design}, scenario {args.scenario}, CPU-only profile, {os.cpu_count()} cores",
        "",
        "| run | recorder | n | e2e p50 ms | e2e p99 ms | inference p50 ms | recorder CPU % | recorder nice "
        "| load avg |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for i, r in enumerate(runs):
        rec = r["cpu_share"].get("recorder")
        nice = r.get("recorder_autogroup_nice")
        lines.append(
            f"| {i} | {'with' if r['recorder'] else 'without'} | {len(r['e2e_ms'])} | "
            f"{p(r['e2e_ms'], 50):.0f} | {p(r['e2e_ms'], 99):.0f} | "
            f"{p(r['stage_ms']['inference'], 50):.0f} | {'-' if rec is None else f'{100 * rec:.0f}'} | "
            f"{'-' if nice is None else nice} | {r['load1'][0]:.1f} -> {r['load1'][1]:.1f} |"
        )
    with_, without = arm(runs, True), arm(runs, False)
    lines += [
        "",
        "| quantity | n with / without | p50 with | p50 without | ratio p50 | p99 with | p99 without |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for k in ("capture to command", *STAGES):
        a, b = with_.get(k, []), without.get(k, [])
        ratio = p(a, 50) / p(b, 50) if b else float("nan")
        flag = " **over**" if k == "capture to command" and ratio > TARGET_RATIO else ""
        lines.append(
            f"| {k} | {len(a)} / {len(b)} | {p(a, 50):.1f} | {p(b, 50):.1f} | {ratio:.3f}{flag} | "
            f"{p(a, 99):.1f} | {p(b, 99):.1f} |"
        )
    pairs = [
        p(a["e2e_ms"], 50) / p(b["e2e_ms"], 50) if a["recorder"] else p(b["e2e_ms"], 50) / p(a["e2e_ms"], 50)
        for a, b in zip(runs[::2], runs[1::2], strict=False)
    ]
    lines.append("\nratio of e2e medians per pair (with / without): " + ", ".join(f"{x:.2f}" for x in pairs))
    if len(pairs) >= 2:
        lines.append(f"median of the per-pair ratios: {float(np.median(pairs)):.3f}")
        lo, hi = pair_bootstrap(runs)
        lines.append(
            f"pooled p50 ratio, 95 % interval over resampled pairs (2,000 draws): {lo:.3f} .. {hi:.3f}"
        )
    per_run = [p(r["e2e_ms"], 50) for r in runs if r["e2e_ms"]]
    if len(per_run) >= 2:
        lines.append(
            f"\nrun-to-run spread of the e2e median: {min(per_run):.0f} .. {max(per_run):.0f} ms "
            f"(target ratio <= {TARGET_RATIO}); a ratio inside that spread is noise, not recorder cost"
        )
    return "\n".join(lines)


def segment_index(f: Path) -> tuple[str, int]:
    """Sort key: the folder, then the run or segment number (run10 after run9)."""
    name = f.parent.name if f.name == "impact.json" else f.stem
    digits = "".join(c for c in name.split("_")[0] if c.isdigit())
    return (str(f.parent.parent if f.name == "impact.json" else f.parent), int(digits or 0))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", choices=("toggle", "runs"), default="toggle", help="design (default toggle)")
    ap.add_argument("--pairs", type=int, default=4, help="with/without pairs (default 4)")
    ap.add_argument("--segment", type=float, default=45.0, help="toggle: seconds per segment (default 45)")
    ap.add_argument("--settle", type=float, default=10.0, help="toggle: seconds dropped per segment")
    ap.add_argument("--duration", type=float, default=60.0, help="runs: seconds per run (default 60)")
    ap.add_argument("--warmup", type=float, default=10.0, help="seconds of samples dropped at the start")
    ap.add_argument("--start-without", action="store_true", help="the first run is without the recorder")
    ap.add_argument("--order", choices=("abba", "alternate"), default="abba", help="run order (default abba)")
    ap.add_argument("--scenario", default="deploy/scenarios/default.yaml")
    ap.add_argument("--model", type=Path, help="ONNX model (default: the shipped one)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/fk_bench_recorder_impact"))
    ap.add_argument("--analyse", nargs="+", type=Path, metavar="DIR", help="no run: pool earlier OUT folders")
    args = ap.parse_args(argv)
    if args.analyse:
        globs = ("run*/impact.json", "toggle/segment*.json")
        found = [f for d in args.analyse for g in globs for f in d.glob(g)]
        runs = [json.loads(f.read_text()) for f in sorted(found, key=segment_index)]
        print(report(runs, args))
        return 0
    from services.launcher.run import shipped_model

    model = args.model or shipped_model()
    if model is None or not Path(model).is_file():
        print(
            "bench_recorder_impact: no model (models/shipped/*.onnx missing; pass --model)", file=sys.stderr
        )
        return 2
    runs = toggle_run(args, Path(model)) if args.mode == "toggle" else []
    separate = order(args.pairs, args.order, args.start_without) if args.mode == "runs" else []
    for i, with_recorder in enumerate(separate):
        r = one_run(i, with_recorder, args, Path(model))
        print(
            f"run {i} ({'with' if r['recorder'] else 'without'}): n={len(r['e2e_ms'])} "
            f"e2e p50 {p(r['e2e_ms'], 50):.0f} ms",
            flush=True,
        )
        runs.append(r)
    text = report(runs, args)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "recorder_impact.md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
