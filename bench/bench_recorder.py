"""Recorder cost: CPU per 100 ms scan period (both sensors) and MB per minute, full rate vs decimated.

Synthetic 128 x 2048 scans of both sensors (services/recorder/sample.py) go through the recorder's
MessageLogger exactly as payloads off Zenoh, into an .rrd in a temp folder. The streams are the default
recorded set (scan, segmentation, sim_truth per sensor; 5 safety commands and 5 vehicle states per
period). CPU is process time (it includes rerun's encoder and writer threads), after a final flush. The
baseline is decoding alone (protobuf + Tensor views), run side by side; medians of --repeats runs.

    .venv/bin/python bench/bench_recorder.py [--periods 20] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import rerun as rr

from services.common import topics
from services.common.codec import decode, from_tensor
from services.common.config import load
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
        rec = rr.RecordingStream("forksense_bench", recording_id=name)
        rec.save(str(path))
        logger = MessageLogger(rec, cfg)
        logger.log_static()
        rec.flush()
        base = path.stat().st_size
        cpu0, wall0 = time.process_time(), time.perf_counter()
        for period in data:
            for key, payload in period:
                logger.handle(key, payload)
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=20, help="100 ms scan periods per run")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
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


if __name__ == "__main__":
    main()
