"""Yard simulator throughput: dual-sensor full-size (128 x 2048) frames per second, embree vs numpy.

    .venv/bin/python bench/bench_sim.py [--frames 10] [--numpy-frames 3] [--resolution 128x2048]

Prints the median time of one dual frame (front + rear_down, both rendered) per backend, the frames
per second and the numpy / embree ratio, plus the cost of writing a frame in SemanticKITTI layout.
Times are wall-clock medians on whatever machine runs it; compare ratios, not absolute numbers.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from forksense.scenario import load_scenario  # noqa: E402
from services.ingest.sim.simulator import SimConfig, YardSimulator  # noqa: E402

SCENARIO = Path(__file__).resolve().parents[1] / "deploy" / "scenarios" / "default.yaml"


def dual_frame_times(backend: str, frames: int, rows: int, cols: int) -> tuple[list, list, YardSimulator]:
    """Wall-clock and process CPU seconds of each dual frame (CPU time is less hit by a busy machine)."""
    sim = YardSimulator(SimConfig(rows=rows, columns=cols, backend=backend), 0, load_scenario(SCENARIO))
    for sid in sim.sensor_ids:  # warm-up: caches, first embree call
        sim.render(sid, t_s=0.0)
    times, cpu = [], []
    for i in range(frames):
        t_s = 1.0 + 0.1 * i
        start, start_cpu = time.perf_counter(), time.process_time()
        for sid in sim.sensor_ids:
            sim.render(sid, t_s=t_s)
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return times, cpu, sim


def write_times(sim: YardSimulator, frames: int) -> list[float]:
    from services.ingest.sim.dataset import write_frame

    times = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(frames):
            scans = [sim.render(sid, t_s=0.1 * i) for sid in sim.sensor_ids]
            start = time.perf_counter()
            for k, scan in enumerate(scans):
                write_frame(Path(tmp), k, i, sim, scan)
            times.append(time.perf_counter() - start)
    return times


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--numpy-frames", type=int, default=3)
    ap.add_argument("--resolution", default="128x2048")
    args = ap.parse_args()
    rows, cols = (int(v) for v in args.resolution.split("x"))
    emb, emb_cpu, sim = dual_frame_times("embree", args.frames, rows, cols)
    num, num_cpu, _ = dual_frame_times("numpy", args.numpy_frames, rows, cols)
    wr = write_times(sim, 3)
    m_e, m_n, m_w = statistics.median(emb), statistics.median(num), statistics.median(wr)
    print(f"yard simulator, dual sensor {rows}x{cols}, scenario {SCENARIO.name}")
    print(f"  load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    for name, m, cpu, n in (("embree", m_e, emb_cpu, len(emb)), ("numpy", m_n, num_cpu, len(num))):
        c = statistics.median(cpu)
        print(
            f"  {name:7s}: median {1e3 * m:7.1f} ms per dual frame = {1 / m:5.2f} dual frames/s "
            f"(CPU {1e3 * c:.1f} ms = {1 / c:.2f}/s; {n} frames)"
        )
    print(f"  ratio numpy / embree: {m_n / m_e:.1f}x")
    print(f"  KITTI write (both sensors, XYZLut + destagger + files): median {1e3 * m_w:.1f} ms")
    print(f"  generation estimate: {1 / (m_e + m_w):.2f} dual frames/s incl. writing")
    return 0


if __name__ == "__main__":
    sys.exit(main())
