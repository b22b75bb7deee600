"""Recorder cost: CPU per 100 ms scan period (both sensors) and MB per minute, full rate vs decimated.

Synthetic 128 x 2048 scans of both sensors (services/recorder/sample.py) go through the recorder's
MessageLogger as the service's taps hand them over (admit, then decode, then log) into an .rrd in a
temp folder. The streams are the default recorded set (scan, segmentation, sim_truth per sensor; 5
safety commands and 5 vehicle states per period). CPU is process time (it includes rerun's encoder and
writer threads), after a final flush. The baseline is decoding alone (protobuf + Tensor views), run side
by side; medians of --repeats runs.

    .venv/bin/python bench/bench_recorder.py [--periods 20] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import services.recorder  # noqa: F401 - first: sets rerun's allocator option (services/recorder/__init__.py)

# isort: split
import rerun as rr

from forksense.config import load
from forksense.contracts import topics
from forksense.contracts.codec import decode, from_tensor
from services.recorder import sample
from services.recorder.config import RecorderConfig
from services.recorder.dispatch import MessageLogger

REPO = Path(__file__).resolve().parents[1]
RECORDED = {s.name for s in topics.recorded()}
FULL = {"every_nth": dict.fromkeys(topics.BY_NAME, 1), "points_every_nth": 1}
TIGHT = {
    "every_nth": {"scan": 10, "segmentation": 5, "sim_truth": 10, "safety_command": 10, "vehicle_state": 10},
    "points_every_nth": 8,
    "image_columns_every_nth": 2,
}


def periods(n: int) -> list[list[tuple[str, bytes]]]:
    """n scan periods of recorded payloads; the scene is cast once per distinct person position."""
    frames = list(sample.sequence(frames=min(n, 6)))
    per = len(frames) // min(n, 6)
    groups = [frames[i * per : (i + 1) * per] for i in range(min(n, 6))]
    keep = [[(k, p) for k, p in g if topics.match(k)[0].name in RECORDED] for g in groups]
    return [keep[i % len(keep)] for i in range(n)]  # same stamps repeat: fine for cost, not for replay


def run_config(name: str, cfg: RecorderConfig, data: list[list[tuple[str, bytes]]]) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "recording.rrd"
        rec = rr.RecordingStream("forksense_bench", recording_id=name, batcher_config=cfg.batcher.rerun())
        rec.save(str(path))
        logger = MessageLogger(rec, cfg)
        logger.log_static()
        rec.flush()
        base = path.stat().st_size
        cpu0, wall0 = time.process_time(), time.perf_counter()
        for period in data:
            for key, payload in period:  # as the service's taps do: decimation first, then decode
                if logger.admit(key):
                    logger.handle_decoded(key, decode(topics.match(key)[0].message, payload))
        rec.flush()
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        size = path.stat().st_size - base
        rec.disconnect()
    n = len(data)
    return {"cpu_ms": cpu / n * 1e3, "wall_ms": wall / n * 1e3, "mb_per_min": size / n * 600 / 2**20}


def decode_only(data: list[list[tuple[str, bytes]]]) -> dict[str, float]:
    cpu0, wall0 = time.process_time(), time.perf_counter()
    for period in data:
        for key, payload in period:
            msg = decode(topics.match(key)[0].message, payload)
            for field in ("range_mm", "reflectivity", "labels", "points_xyz_m", "point_labels"):
                if hasattr(msg, field) and msg.HasField(field):
                    from_tensor(getattr(msg, field))
    n = len(data)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    return {"cpu_ms": cpu / n * 1e3, "wall_ms": wall / n * 1e3, "mb_per_min": 0.0}


def restamped(data: list[list[tuple[str, bytes]]], seconds: float):
    """Yield (due_s, key, payload) at the real rates, with fresh stamps and publisher sequence numbers."""
    seq: dict[str, int] = {}
    for n in range(int(seconds * 10)):
        for key, payload in data[n % len(data)]:
            msg = decode(topics.match(key)[0].message, payload)
            seq[key] = seq.get(key, 0) + 1
            offset_ns = msg.header.stamp_ns - sample.T0_NS - (n % len(data)) * 100_000_000
            msg.header.stamp_ns = time.time_ns() + offset_ns
            msg.header.seq = seq[key]
            yield n * 0.1 + offset_ns * 1e-9, key, msg.SerializeToString()


def start_recorder(tmp: str, overrides: list[str]):
    """The recorder service as its own process, listening on a free loopback port."""
    import socket
    import subprocess
    import sys

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    cmd = [sys.executable, "-m", "services.recorder.service"]
    cmd += ["--config", str(REPO / "deploy/config/recorder.yaml"), "--zenoh-listen", f"tcp/127.0.0.1:{port}"]
    sets = [f"file.path={tmp}/recording.rrd", "file.min_free_mb=0", "zenoh.shm_enabled=false", *overrides]
    for item in sets:
        cmd += ["--set", item]
    return subprocess.Popen(cmd, cwd=REPO, stderr=subprocess.DEVNULL), port


def publish(session, data, seconds: float) -> list[float]:
    """Publish at the real rates; returns each put()'s duration in ms (what the pipeline would feel)."""
    pubs: dict = {}
    puts_ms = []
    t0 = time.perf_counter()
    for due, key, payload in restamped(data, seconds):
        time.sleep(max(0.0, due - (time.perf_counter() - t0)))
        pub = pubs.get(key) or pubs.setdefault(key, session.declare_publisher(key))
        start = time.perf_counter()
        pub.put(payload)
        puts_ms.append((time.perf_counter() - start) * 1e3)
    return puts_ms


def latest(sub, wait_s: float = 3.0):
    """The newest sample waiting in a ring channel, waiting up to wait_s for one."""
    end, last = time.monotonic() + wait_s, None
    while time.monotonic() < end and last is None:
        while (got := sub.try_recv()) is not None:
            last = got
        time.sleep(0.05)
    return last


def run_service(overrides: list[str], data, seconds: float) -> dict[str, float]:
    import signal

    import numpy as np
    import psutil
    import zenoh

    from forksense.contracts.messages import Health
    from node.session import ZenohSettings, open_session

    with tempfile.TemporaryDirectory() as tmp:
        proc, port = start_recorder(tmp, overrides)
        session = open_session(ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"], listen=[], shm_enabled=False))
        health = session.declare_subscriber("fk/fk1/health/recorder", zenoh.handlers.RingChannel(1))
        latest(health, 30.0)
        time.sleep(0.5)  # its subscribers are declared right after its first Health
        cpu0, t0 = sum(psutil.Process(proc.pid).cpu_times()[:2]), time.perf_counter()
        puts_ms = publish(session, data, seconds)
        time.sleep(1.0)  # let it catch up and one Health carry the counts
        cpu, wall = sum(psutil.Process(proc.pid).cpu_times()[:2]) - cpu0, time.perf_counter() - t0
        counters = decode(Health, latest(health).payload.to_bytes()).counters
        session.close()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        size = sum(p.stat().st_size for p in Path(tmp).glob("*.rrd"))
    ours = {c: v for c, v in counters.items() if not c.endswith(":health")}  # its own Health is tapped too
    total = {k: sum(v for c, v in ours.items() if c.startswith(k)) for k in ("received:", "dropped:")}
    return {
        "cpu_pct_core": cpu / wall * 100,
        "mb_per_min": size / 2**20 / seconds * 60,
        "sent": len(puts_ms),
        "received": total["received:"],
        "dropped": total["dropped:"],
        "put_p50_ms": float(np.percentile(puts_ms, 50)),
        "put_p99_ms": float(np.percentile(puts_ms, 99)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=20, help="100 ms scan periods per run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--service", type=float, default=0.0, metavar="SECONDS",
                    help="also run the recorder service on loopback for this long per config")  # fmt: skip
    args = ap.parse_args()
    if args.service > 0:
        service_table(periods(6), args.service)
    data = periods(args.periods)
    payload_mb = sum(len(p) for _, p in data[0]) / 2**20
    print(f"{len(data[0])} payloads per period, {payload_mb:.1f} MiB in per period (both sensors)")
    configs = {
        "full rate": RecorderConfig(decimation=FULL),
        "default (deploy/config/recorder.yaml)": load(RecorderConfig, REPO / "deploy/config/recorder.yaml"),
        "tight": RecorderConfig(decimation=TIGHT),
    }
    results: dict[str, list[dict[str, float]]] = {"baseline: decode only": []}
    results.update({k: [] for k in configs})
    for _ in range(args.repeats):  # interleaved, so drift on the shared machine hits all alike
        results["baseline: decode only"].append(decode_only(data))
        for name, cfg in configs.items():
            results[name].append(run_config(name, cfg, data))
    base = statistics.median(r["cpu_ms"] for r in results["baseline: decode only"])
    print(f"{'config':40s} {'CPU ms/period':>14s} {'x baseline':>10s} {'wall ms':>8s} {'MB/min':>8s}")
    for name, runs in results.items():
        med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        ratio = med["cpu_ms"] / base if base > 0 else float("nan")
        cpu, wall, mb = med["cpu_ms"], med["wall_ms"], med["mb_per_min"]
        print(f"{name:40s} {cpu:14.1f} {ratio:10.1f} {wall:8.1f} {mb:8.1f}")


def service_table(data, seconds: float) -> None:
    full = [f"decimation.every_nth.{k}=1" for k in topics.BY_NAME] + ["decimation.points_every_nth=1"]
    print(f"recorder service on loopback, {seconds:g} s at 10 Hz scans / 50 Hz control, both sensors:")
    print(f"{'config':12s} {'CPU % core':>10s} {'MB/min':>8s} {'sent':>6s} {'recv':>6s} {'dropped':>8s} "
          f"{'put p50 ms':>10s} {'put p99 ms':>10s}")  # fmt: skip
    # baseline: the same process and transport, every message decoded, none logged
    none = [f"decimation.every_nth.{k}=1000000" for k in topics.BY_NAME]
    for name, overrides in (("decode only", none), ("default", []), ("full rate", full)):
        r = run_service(overrides, data, seconds)
        counts = f"{r['sent']:6d} {r['received']:6d} {r['dropped']:8d}"
        print(f"{name:12s} {r['cpu_pct_core']:10.0f} {r['mb_per_min']:8.0f} {counts} "
              f"{r['put_p50_ms']:10.2f} {r['put_p99_ms']:10.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
