"""Repro for the recorder's RSS sawtooth (issue 8): the recorder's own logging path into one FileSink.

The recorder's MessageLogger and Sinks (services/recorder, so exactly the entities and components the
service logs, and its rotation and flushes) get the demo graph's streams at their rates, after the
default decimation: per sensor the scan (range + reflectivity images), the segmentation (labelled points,
label image, latency scalars) and the ground truth; safety commands, vehicle states and simulator poses
at 50 Hz; Health of --services services at 1 Hz. Messages are built once (sample.py's synthetic yard)
and re-stamped, so the script costs little besides rerun itself (no Zenoh, no protobuf decoding).
Every --every-s seconds it prints the process RSS, where it is (glibc heap, the 1 GiB mimalloc arenas of
rerun and pyarrow, other anonymous and file-backed maps), the .rrd size and the rows logged; at the end
each thread's CPU time and each file's chunk count (`rerun rrd stats`).

    .venv/bin/python bench/repro_recorder_rss.py --minutes 10 --issue8   # as the recorder was
    .venv/bin/python bench/repro_recorder_rss.py --minutes 10            # RecorderConfig() as it ships
    ... --speed 2   # message clock 2x the wall clock, flush tick and flush period scaled alike

What it showed on rerun-sdk 0.31.4 (mimalloc 3.1.5 inside), 10 minutes at 1x, 2 shared cores at load 5-10:
- --issue8 (rerun's 200 ms tick, no periodic flush, mimalloc's 1 s purge delay): RSS 242 -> 451 MB and
  still rising (~0.2 MB per MB written), 1011 MB and 53,698 chunks in the file; closing the file gave
  back 197 MB. Two parts: rerun's footer index (a row per chunk, ~3 kB; ~90 chunks/s at a 200 ms tick)
  and the pages rerun's threads freed, which its allocator keeps while they stay busy.
- with the 2 s tick, one more change is not enough: no flushes +163 MB at 9.5 minutes and rising;
  flushes with mimalloc's purge delay level off at ~+77 MB; purge delay 0 without flushes keeps rising.
- the shipped config (2 s tick, a flush every 10 s, purge delay 0): 261 MB after the first minute, then
  264-275 MB to the end (938 MB, 7,162 chunks); closing the file gave back 20 MB (the footer index).
  CPU: ~11 % of a core vs ~9.5 % (page faults of the file writer).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


def rss_parts() -> str:
    """Where the RSS is (Linux /proc/self/smaps): glibc's [heap], mimalloc's 1 GiB arenas (rerun's and
    pyarrow's allocators reserve their memory that way), other anonymous maps, file-backed maps."""
    try:
        text = Path("/proc/self/smaps").read_text()
    except OSError:
        return ""
    parts = {"heap": 0, "arenas": 0, "anon": 0, "file": 0}
    kind = "anon"
    for line in text.splitlines():
        head = re.match(r"^([0-9a-f]+)-([0-9a-f]+) \S+ \S+ \S+ \S+\s*(.*)$", line)
        if head:
            size, name = int(head.group(2), 16) - int(head.group(1), 16), head.group(3)
            kind = "heap" if name == "[heap]" else "file" if name.startswith("/") else "anon"
            kind = "arenas" if kind == "anon" and size >= 512 << 20 else kind
        elif line.startswith("Rss:"):
            parts[kind] += int(line.split()[1])
    return " ".join(f"{k} {v / 1024:.0f}" for k, v in parts.items())


def thread_cpu_s() -> dict[str, float]:
    """Thread name -> CPU seconds so far (Linux /proc; threads of one name summed)."""
    out: dict[str, float] = {}
    tick = os.sysconf("SC_CLK_TCK")
    for task in Path("/proc/self/task").glob("*"):
        try:
            stat = (task / "stat").read_text()
        except OSError:
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


def chunks_in(path: Path) -> str:
    rerun = Path(sys.executable).with_name("rerun")
    try:
        out = subprocess.run(
            [str(rerun), "rrd", "stats", str(path)], capture_output=True, text=True, timeout=600
        ).stdout
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"? ({exc})"
    found = re.search(r"num_chunks\s*=\s*([\d\s]+)", out)
    return found.group(1).replace(" ", "").strip() if found else "?"


def parse(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=3.0, help="message-clock minutes to log")
    ap.add_argument("--speed", type=float, default=1.0, help="message clock / wall clock (ticks scaled)")
    ap.add_argument("--scan-hz", type=float, default=10.0, help="scan / truth rate per sensor")
    ap.add_argument("--seg-hz", type=float, default=1.6, help="segmentation rate per sensor (CPU demo)")
    ap.add_argument("--services", type=int, default=8, help="services sending Health at 1 Hz")
    ap.add_argument("--issue8", action="store_true",
                    help="as at issue 8: 200 ms tick, no periodic flush, 1 s purge delay")  # fmt: skip
    ap.add_argument("--flush-tick-s", type=float, help="rerun batcher flush tick (default: the recorder's)")
    ap.add_argument("--flush-every-s", type=float, help="periodic flush (default: the recorder's; 0: none)")
    ap.add_argument("--purge-delay-ms", help="MIMALLOC_PURGE_DELAY (default: what services.recorder sets)")
    ap.add_argument("--rotate-s", type=float, help="rotate the file after this much capture time")
    ap.add_argument("--sink", choices=("file", "none"), default="file",
                    help="none: set_sinks() with no sink after the start (rerun drops the data)")  # fmt: skip
    ap.add_argument("--streams", help="comma list: only these (scan,sim_truth,segmentation,safety_command,"
                    "vehicle_state,sim_pose,health)")  # fmt: skip
    ap.add_argument("--every-s", type=float, default=30.0, help="print every this many wall seconds")
    ap.add_argument("--json", type=Path, help="also write the RSS samples and the end state here")
    ap.add_argument("--out", type=Path, help="folder for the .rrd files (default: a temp folder, removed)")
    args = ap.parse_args(argv)
    if args.issue8:
        args.flush_tick_s = 0.2 if args.flush_tick_s is None else args.flush_tick_s
        args.flush_every_s = 0 if args.flush_every_s is None else args.flush_every_s
        args.purge_delay_ms = args.purge_delay_ms or "1000"
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    if args.purge_delay_ms is not None:  # before rerun (and its mimalloc) is loaded
        os.environ["MIMALLOC_PURGE_DELAY"] = args.purge_delay_ms
    import services.recorder as recorder  # before rerun, as in the service: it sets the purge delay

    # isort: split
    import numpy as np
    import rerun as rr

    from forksense.contracts import messages as m
    from forksense.contracts import topics
    from node.heap import tune_heap
    from services.recorder import sample
    from services.recorder.config import BatcherConfig, RecorderConfig
    from services.recorder.dispatch import MessageLogger
    from services.recorder.sinks import Sinks

    file = {"path": "recording.rrd", "rotate_mb": None, "rotate_s": args.rotate_s, "min_free_mb": 0}
    shipped = RecorderConfig(mounts_file=None).batcher
    batcher = BatcherConfig(
        flush_tick_s=args.flush_tick_s or shipped.flush_tick_s,
        flush_every_s=shipped.flush_every_s if args.flush_every_s is None else (args.flush_every_s or None),
    )
    # decimation: the default, as deploy/config/recorder.yaml sets it
    cfg = RecorderConfig(mounts_file=None, file=file, batcher=batcher)
    tune_heap(cfg.heap)  # as the service does (node/runtime.py)
    out = args.out or Path(tempfile.mkdtemp(prefix="fk_rss_repro_"))
    out.mkdir(parents=True, exist_ok=True)
    cfg.file.path = out / "recording.rrd"
    scaled = BatcherConfig(flush_tick_s=batcher.flush_tick_s / args.speed)
    rec = rr.RecordingStream("forksense", recording_id="rss-repro", batcher_config=scaled.rerun())
    logger = MessageLogger(rec, cfg)
    sinks = Sinks(rec, cfg.file, None, None, logger.log_static)
    logger.tick = sinks.tick
    sinks.open()
    if args.sink == "none":
        rec.set_sinks()
    flush_every_wall_s = batcher.flush_every_s / args.speed if batcher.flush_every_s else None

    sensors = ["front", "rear_down"]
    frames = {}
    for sensor in sensors:
        c = sample.cast(sample.EXTRINSICS[sensor], 8.0)
        frames[sensor] = dict(sample.lidar_messages(sensor, c, sample.T0_NS, 1))
    keys = {s: {k: topics.stream(k).format(vehicle="fk1", sensor=s) for k in frames[s]} for s in sensors}
    services = [f"svc{i}" for i in range(args.services)]
    health = {}
    for svc in services:
        health[svc] = m.Health(header=sample.header(sample.T0_NS, 1, svc), service=svc, ok=True)
        health[svc].stage_p50_ms, health[svc].stage_p99_ms = 3.0, 9.0
    control = {
        "safety_command": sample.safety_command(sample.T0_NS, 1, 8.0, 1.5),
        "vehicle_state": m.VehicleState(header=sample.header(sample.T0_NS, 1, "vehicle_sim"), speed_mps=1.5),
        "sim_pose": m.VehicleState(header=sample.header(sample.T0_NS, 1, "vehicle_sim"), x_m=1.0, y_m=2.0),
    }
    # (period in message ns, stream, sensor or service); each event re-stamps one message and logs it
    events = [(int(1e9 / args.scan_hz), st, s) for s in sensors for st in ("scan", "sim_truth")]
    events += [(int(1e9 / args.seg_hz), "segmentation", s) for s in sensors]
    events += [(20_000_000, name, "") for name in control]
    events += [(1_000_000_000, "health", svc) for svc in services]
    if args.streams:
        events = [e for e in events if e[1] in set(args.streams.split(","))]
    next_ns, seq = [0] * len(events), [0] * len(events)

    def send(stream: str, who: str, stamp: int, n: int) -> None:
        if stream == "health":
            msg, key = health[who], f"fk/fk1/health/{who}"
        elif stream in control:
            msg, key = control[stream], topics.stream(stream).format(vehicle="fk1")
        else:
            msg, key = frames[who][stream], keys[who][stream]
        msg.header.stamp_ns, msg.header.seq = stamp, n
        logger.handle_message(stream, topics.match(key)[1], msg, key)

    print(
        f"rerun-sdk {rr.__version__}, flush tick {batcher.flush_tick_s:g} s, periodic flush "
        f"{batcher.flush_every_s or 'none'}, MIMALLOC_PURGE_DELAY={os.environ.get('MIMALLOC_PURGE_DELAY')}"
        f"{'' if recorder.PURGE_DELAY_SET else ' (too late: rerun was loaded already)'}, "
        f"speed x{args.speed:g}, scans {args.scan_hz:g} Hz, segmentation {args.seg_hz:g} Hz, "
        f"{args.services} Health senders, files in {out}"
    )
    head = f"{'wall s':>7s} {'msg s':>7s} {'RSS MB':>7s} {'dRSS':>6s} {'file MB':>8s} {'files':>5s}"
    print(f"{head} {'rows':>8s}  MB by kind")
    total_ns, wall0, last_print, rss0 = int(args.minutes * 60e9), time.perf_counter(), -1e9, rss_mb()
    peak, samples = rss0, []
    while True:
        i = int(np.argmin(next_ns))
        t_ns = next_ns[i]
        if t_ns > total_ns:
            break
        lag = t_ns / 1e9 / args.speed - (time.perf_counter() - wall0)
        if lag > 0:
            time.sleep(lag)
        seq[i] += 1
        send(events[i][1], events[i][2], sample.T0_NS + t_ns, seq[i])
        next_ns[i] += events[i][0]
        sinks.flush_due(time.monotonic(), flush_every_wall_s)  # as the service's loop does
        wall = time.perf_counter() - wall0
        if wall - last_print >= args.every_s:
            last_print = wall
            r = rss_mb()
            peak = max(peak, r)
            samples.append((round(wall, 2), round(t_ns / 1e9, 2), round(r, 1)))
            size = sinks.current.stat().st_size / 2**20 if sinks.current and sinks.current.exists() else 0
            rows = sum(v for k, v in logger.counters.items() if k.startswith("logged:"))
            line = f"{wall:7.0f} {t_ns / 1e9:7.0f} {r:7.0f} {r - rss0:+6.0f} {size:8.1f}"
            print(f"{line} {len(sinks.paths):5d} {rows:8d}  {rss_parts()}", flush=True)
    rec.flush()
    cpu = thread_cpu_s()
    busy = sorted(((k, v) for k, v in cpu.items() if v >= 0.05), key=lambda x: -x[1])
    print("CPU s per thread: " + ", ".join(f"{k} {v:.1f}" for k, v in busy))
    end = rss_mb()
    sinks.close()
    time.sleep(0.5)
    closed = rss_mb()
    print(
        f"end: RSS {end:.0f} MB (start {rss0:.0f}, peak {max(peak, end):.0f}); after the file is closed "
        f"{closed:.0f} MB; wall {time.perf_counter() - wall0:.0f} s; {sinks.counters['flushes']} flushes"
    )
    for p in sinks.paths:
        if p.exists():
            print(f"  {p.name}: {p.stat().st_size / 2**20:.1f} MB, {chunks_in(p)} chunks")
    if args.json:
        summary = {"start_mb": rss0, "samples": samples, "end_mb": end, "closed_mb": closed}
        summary["flushes"] = sinks.counters["flushes"]
        args.json.write_text(json.dumps(summary) + "\n")
    if args.out is None:
        for p in out.glob("*.rrd"):
            p.unlink()
        os.rmdir(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
