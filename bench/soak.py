"""Soak run (not in CI): the demo graph for N minutes at its configured rates, sampled every few seconds.

Samples the memory of every process (psutil, children included): RSS, USS (private) and RSS less the
shared-memory pages it has touched (RssShmem in /proc/PID/status: the Zenoh publishing and transport
pools of other processes, shared and bounded by the pools' sizes, which become resident in a reader
as the pools' rings come round); from Health each service's drops and errors and the stream latency p99;
the safety state and capture-to-command latency from the commands. Writes DIR/soak.csv, DIR/soak.png and
DIR/soak.md; prints per-process growth after the warm-up (first to last sample, and the fitted trend
that the <= 5 % target is judged on) and the drops that are not expected (latest-wins skips are).
--rate-hz sets both simulated sensors' rate (the demo graph's own is 2.5 Hz, what this 2-core box can
ray-cast and segment; at 10 Hz the pipeline runs saturated and the ring channels skip what it cannot
take: latest-wins drops, expected).
Where a process's private memory grows, the per-mapping columns (smaps: glibc's main heap, its thread
arenas, other anonymous mappings) and the services' own heap log lines (`--set
SERVICE:heap.report_every_s=60`: glibc's in-use vs freed-but-kept) say where; `--env SERVICE:NAME=VALUE`
sets an environment variable for one service (PYTHONTRACEMALLOC=1 adds Python's traced memory).
Run: .venv/bin/python bench/soak.py --minutes 30 [--rate-hz 10] --model M.onnx --out out/soak
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO_ROOT))

RSS_TARGET_PCT = 5.0
EXPECTED = ("dropped",)  # latest-wins skips on the ring channels: by design on a loaded box


def rss_shmem_kb(pid: int) -> int:
    """RssShmem of /proc/PID/status (kB): resident shared-memory pages (/dev/shm, SysV, shared anon)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("RssShmem:"):
            return int(line.split()[1])
    return 0


def memory_mb(popen) -> tuple[float, float, float]:
    """(RSS, USS, RSS less shared memory) of a process and its children. RSS counts the shared-memory
    pages a process has mapped and read (the publishers' pools, bounded by their size); USS is its
    private memory only; the third is RSS without those pool pages (its heap, stacks, code)."""
    import psutil

    try:
        procs = [p := psutil.Process(popen.pid), *p.children(recursive=True)]
        full = [q.memory_full_info() for q in procs]
        shmem_mb = sum(rss_shmem_kb(q.pid) for q in procs) / 1024
        rss_mb = sum(f.rss for f in full) / 2**20
        return rss_mb, sum(f.uss for f in full) / 2**20, rss_mb - shmem_mb
    except (psutil.NoSuchProcess, psutil.AccessDenied, FileNotFoundError, ProcessLookupError):
        return float("nan"), float("nan"), float("nan")


ARENA_SPAN = 64 << 20  # glibc's per-thread heaps: 64 MiB reservations, 64 MiB aligned (HEAP_MAX_SIZE)
PARTS = ("heap", "arena", "anon")  # where private memory lives, by mapping (smaps_mb)


def smaps_mb(pid: int) -> dict[str, float]:
    """A process's private memory by the mapping it lives in (/proc/PID/smaps), MiB:
    heap: glibc's main arena ([heap]); arena: anonymous mappings inside a 64 MiB aligned reservation
    (glibc's thread arenas; the zenoh runtime's threads allocate there); anon: every other anonymous
    mapping (mimalloc's segments in rerun, Python's object arenas, thread stacks, big numpy arrays)."""
    out = dict.fromkeys(PARTS, 0.0)
    part = None
    for line in Path(f"/proc/{pid}/smaps").read_text().splitlines():
        head = line.split(maxsplit=5)
        if "-" in head[0] and not head[0].endswith(":"):  # a mapping's first line: range perms ... [path]
            start, end = (int(x, 16) for x in head[0].split("-"))
            path = head[5] if len(head) > 5 else ""
            aligned = start % ARENA_SPAN == 0 and end - start <= ARENA_SPAN
            part = "heap" if path == "[heap]" else None if path else "arena" if aligned else "anon"
        elif part and head[0] in ("Private_Clean:", "Private_Dirty:"):
            out[part] += int(head[1]) / 1024
    return out


def parts_mb(popen) -> dict[str, float]:
    import psutil

    try:
        procs = [p := psutil.Process(popen.pid), *p.children(recursive=True)]
        per = [smaps_mb(q.pid) for q in procs]
    except (psutil.NoSuchProcess, FileNotFoundError, ProcessLookupError):
        return dict.fromkeys(PARTS, float("nan"))
    return {k: sum(d[k] for d in per) for k in PARTS}


def sample(live, t0: float) -> list[dict]:
    """One row per process: RSS, restarts; with Health drops/errors/latency where the service has one."""
    obs = live.monitor.obs
    rows = []
    for st in live.sup.states:
        h = obs.health.get(st.spec.name)
        rss, uss, noshm = memory_mb(st.popen) if st.alive else (float("nan"),) * 3
        parts = parts_mb(st.popen) if st.alive else dict.fromkeys(PARTS, float("nan"))
        rows.append(
            {
                "t_s": round(time.monotonic() - t0, 1),
                "process": st.spec.name,
                "rss_mb": round(rss, 1),
                "uss_mb": round(uss, 1),
                "rss_noshm_mb": round(noshm, 1),
                **{f"{k}_mb": round(v, 1) for k, v in parts.items()},
                "restarts": st.restarts,
                "dropped": sum(i.dropped for i in h.inputs) if h else 0,
                "errors": sum(i.errors for i in h.inputs) if h else 0,
                "counters": sum(v for k, v in h.counters.items() if "drop" in k or "error" in k) if h else 0,
                "latency_p99_ms": round(max((i.latency_p99_ms for i in h.inputs), default=0.0), 1)
                if h
                else 0,
                "safety_state": obs.events[-1]["state"] if obs.events else "",
            }
        )
    return rows


def growth(rows: list[dict], warmup_s: float, key: str = "rss_mb") -> dict[str, tuple[float, ...]]:
    """process -> (first value after warm-up, last value, growth % first to last, trend %, trend in the
    column's unit) of `key` (a memory column). The trend is the least-squares line through every sample
    after warm-up, over the span (as a % of its start, and in MB): a leak shows as a slope, while the
    first-to-last figure also carries the sample-to-sample swing of a heap (10-35 MB here) and says
    growth where there is only noise."""
    out = {}
    for name in dict.fromkeys(r["process"] for r in rows):
        v = [(r["t_s"], r[key]) for r in rows if r["process"] == name and not np.isnan(r.get(key, np.nan))]
        v = [x for x in v if x[0] >= warmup_s] or v
        if len(v) >= 2:
            t, y = np.array(v).T
            slope, icpt = np.polyfit(t, y, 1) if len(v) >= 3 else (0.0, y[0])
            start = icpt + slope * t[0]
            trend = 100.0 * slope * (t[-1] - t[0]) / start
            out[name] = (y[0], y[-1], 100.0 * (y[-1] - y[0]) / y[0], trend, slope * (t[-1] - t[0]))
    return out


def report(rows: list[dict], e2e_ms: list[float], warmup_s: float, minutes: float) -> str:
    lines = [
        f"soak: {minutes:.1f} min, memory from t = {warmup_s:.0f} s (the scenario's first minutes exercise "
        f"code paths once: warm-up); growth target <= {RSS_TARGET_PCT:.0f} %, judged on the fitted trend",
        "",
        "| process | RSS MB start -> end | RSS growth % (trend) | USS MB start -> end | USS growth % (trend) "
        "| RSS less shm MB start -> end | RSS less shm growth % (trend) "
        "| restarts | dropped | errors | counted drops |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    last = {r["process"]: r for r in rows}
    nans = (np.nan,) * 5
    uss, noshm = growth(rows, warmup_s, "uss_mb"), growth(rows, warmup_s, "rss_noshm_mb")

    def cells(a: float, b: float, g: float, trend: float, *_: float) -> str:
        over = " **over**" if trend > RSS_TARGET_PCT else ""
        return f"{a:.0f} -> {b:.0f} | {g:+.1f} ({trend:+.1f}{over})"

    for name, rss in growth(rows, warmup_s).items():
        r = last[name]
        lines.append(
            f"| {name} | {cells(*rss)} | {cells(*uss.get(name, nans))} | {cells(*noshm.get(name, nans))} | "
            f"{r['restarts']} | {r['dropped']} | {r['errors']} | {r['counters']} |"
        )
    over = [n for n, g in uss.items() if g[3] > RSS_TARGET_PCT]
    if over and all(f"{k}_mb" in rows[0] for k in PARTS):
        lines += [
            "",
            "where the private memory of those over target went (smaps; MB first -> last, trend MB):",
        ]
        for name in over:
            cells_ = []
            for k in PARTS:  # round first: a flat fitted trend prints +0, never -0
                g = growth(rows, warmup_s, f"{k}_mb").get(name)
                if g:
                    cells_.append(f"{k} {g[0]:.0f} -> {g[1]:.0f} ({round(g[4]) + 0:+d})")
            lines.append(f"- {name}: " + ", ".join(cells_))
    if e2e_ms:
        p50, p99 = np.percentile(e2e_ms, [50, 99])
        lines.append(f"\ncapture to command: p50 {p50:.0f} ms, p99 {p99:.0f} ms (n={len(e2e_ms)})")
    bad = [r["process"] for r in last.values() if r["errors"] or r["restarts"]]
    lines.append(f"unexpected (decode errors or restarts): {bad or 'none'}")
    return "\n".join(lines)


def default_warmup_s(minutes: float) -> float:
    return min(300.0, minutes * 60 / 6)


def plot(rows: list[dict], png: Path, warmup_s: float | None = None) -> None:
    """RSS, private memory (USS) and the Health input latency p99 of every process over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(9, 10), sharex=True)
    for i, name in enumerate(dict.fromkeys(r["process"] for r in rows)):
        mine = [r for r in rows if r["process"] == name]
        t = [r["t_s"] for r in mine]
        color = plt.cm.tab10(i % 10)  # one colour per process in every panel
        a1.plot(t, [r["rss_mb"] for r in mine], label=name, color=color)
        a2.plot(t, [r.get("uss_mb", np.nan) for r in mine], label=name, color=color)
        lat = [r["latency_p99_ms"] for r in mine]
        if any(lat):
            a3.plot(t, lat, label=name, color=color)
    for ax, label in ((a1, "RSS MB"), (a2, "USS (private) MB"), (a3, "input latency p99 ms (Health)")):
        ax.set_ylabel(label)
        ax.legend(fontsize=7, ncol=3)
        if warmup_s:
            ax.axvline(warmup_s, color="k", lw=0.8, ls=":")  # memory is judged after this line
    a3.set_xlabel("s")
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)


def run(
    minutes: float,
    every_s: float,
    model: Path,
    out: Path,
    recorder: bool,
    rate_hz: float | None = None,
    warmup_s: float | None = None,
    overrides: list[tuple[str, str, object]] | None = None,
    env: list[tuple[str, str, str]] | None = None,
) -> int:
    from services.launcher.demo import LiveGraph
    from services.launcher.run import prepare_demo

    period = {"source.period_ms": round(1000 / rate_hz)} if rate_hz else {}
    extra: dict[str, dict] = {"ingest_front": dict(period), "ingest_rear_down": dict(period)}
    for service, key, value in overrides or []:
        extra.setdefault(service, {})[key] = value
    setup = prepare_demo(
        out,
        model,
        extra=extra,
        without=frozenset() if recorder else frozenset({"recorder"}),
    )
    names = {st.spec.name: st.spec for st in setup.sup.states}
    for service, name, value in env or []:
        if service not in names:
            raise SystemExit(f"soak: --env {service}:{name}: no service {service!r} in {sorted(names)}")
        names[service].env[name] = value
    rows: list[dict] = []
    t0 = time.monotonic()
    try:
        with LiveGraph(setup.sup, setup.settings) as live:
            while time.monotonic() - t0 < minutes * 60:
                time.sleep(every_s)
                rows += sample(live, t0)
                r = {x["process"]: x["rss_mb"] for x in rows[-len(live.sup.states) :]}
                print(
                    f"[{rows[-1]['t_s']:6.0f} s] " + " ".join(f"{k}={v:.0f}" for k, v in r.items()),
                    flush=True,
                )
            e2e = list(live.monitor.obs.end_to_end_ms)
    finally:
        setup.sup.stop()
    with (out / "soak.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    plot(rows, out / "soak.png", default_warmup_s(minutes) if warmup_s is None else warmup_s)
    (out / "soak_e2e.json").write_text(json.dumps(e2e))
    text = report(rows, e2e, default_warmup_s(minutes) if warmup_s is None else warmup_s, minutes)
    text += f"\nsensor rate: {f'{rate_hz:g} Hz each' if rate_hz else 'the demo graph default (2.5 Hz each)'}"
    text += f"; overrides: {overrides}" if overrides else ""
    text += f"; environment: {env}" if env else ""
    (out / "soak.md").write_text(text + "\n")
    print(text)
    print(f"\n{out / 'soak.csv'}, {out / 'soak.png'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--every", type=float, default=5.0, metavar="S", help="sampling period (default 5 s)")
    p.add_argument("--model", type=Path, help="ONNX model (default: the shipped one)")
    p.add_argument("--out", type=Path, default=Path("out/soak"))
    p.add_argument("--no-recorder", action="store_true", help="leave the rerun recorder out")
    p.add_argument("--rate-hz", type=float, help="both simulated sensors' rate (default: the graph's 2.5 Hz)")
    p.add_argument("--warmup", type=float, metavar="S", help="seconds not judged (default min(300, run/6))")
    p.add_argument("--analyse", type=Path, metavar="DIR", help="no run: the report of DIR/soak.csv again")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SERVICE:KEY=VALUE",
        help="a config override for one service, e.g. recorder:file.rotate_mb=64 (repeatable)",
    )
    p.add_argument(
        "--env",
        action="append",
        default=[],
        metavar="SERVICE:NAME=VALUE",
        help="an environment variable for one service, e.g. recorder:MALLOC_ARENA_MAX=2 (repeatable)",
    )
    args = p.parse_args(argv)
    if args.analyse:
        return analyse(args.analyse, args.warmup)
    from services.launcher.run import shipped_model

    model = args.model or shipped_model()
    if model is None or not model.is_file():
        print("soak: no model (models/shipped/*.onnx missing; pass --model)", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    try:
        overrides = [parse_override(item) for item in args.set]
        env = [parse_env(item) for item in args.env]
    except ValueError as exc:
        print(f"soak: {exc}", file=sys.stderr)
        return 2
    out = args.out.resolve()
    return run(
        args.minutes, args.every, model, out, not args.no_recorder, args.rate_hz, args.warmup, overrides, env
    )


def parse_override(item: str) -> tuple[str, str, object]:
    """ "recorder:file.rotate_mb=64" -> ("recorder", "file.rotate_mb", 64) (the value read as YAML)."""
    import yaml

    service, sep, rest = item.partition(":")
    key, eq, value = rest.partition("=")
    if not (sep and eq and service and key):
        raise ValueError(f"--set {item!r}: expected SERVICE:KEY=VALUE")
    return service, key, yaml.safe_load(value)


def parse_env(item: str) -> tuple[str, str, str]:
    """ "recorder:MALLOC_ARENA_MAX=2" -> ("recorder", "MALLOC_ARENA_MAX", "2")."""
    service, sep, rest = item.partition(":")
    name, eq, value = rest.partition("=")
    if not (sep and eq and service and name):
        raise ValueError(f"--env {item!r}: expected SERVICE:NAME=VALUE")
    return service, name, value


def analyse(folder: Path, warmup_s: float | None) -> int:
    with (folder / "soak.csv").open() as f:
        rows = [
            {
                k: v
                if k in ("process", "safety_state")
                else float(v)
                if k.endswith(("_s", "_mb", "_ms"))
                else int(float(v))
                for k, v in r.items()
            }
            for r in csv.DictReader(f)
        ]
    e2e_path = folder / "soak_e2e.json"
    e2e = json.loads(e2e_path.read_text()) if e2e_path.is_file() else []
    minutes = max(r["t_s"] for r in rows) / 60
    warmup_s = default_warmup_s(minutes) if warmup_s is None else warmup_s
    plot(rows, folder / "soak.png", warmup_s)
    print(report(rows, e2e, warmup_s, minutes))
    print(f"\n{folder / 'soak.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
