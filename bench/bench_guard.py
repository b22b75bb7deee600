"""Cost of the geometric guard (services/safety/guard.py) per 128 x 2048 Frame (goal <= 10 ms, one core).

The Frame is ray-cast (tests/safety/guard_scenes.py): the front roof mount over a yard pitched 2 deg
with a 10 % ramp, three boxes and a person. Prints the median thread CPU time and wall time of
`guard.scan` over the repeats, beside a baseline measured in the same run: the same polar-grid
lowest-point binning written in plain numpy (np.minimum.at), without the ground walk, the obstacle
pass or the hazard and blind checks. The ratio guard / baseline says how much the numba kernels save
over numpy; CPU time is what "one core" means on a shared, loaded box (the load is printed).
Run: .venv/bin/python bench/bench_guard.py [--repeats N]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "safety"))


def numpy_binning(
    xyz: np.ndarray,
    valid: np.ndarray,
    origin: tuple[float, float],
    sectors: int,
    bin_m: float,
    range_m: float,
) -> np.ndarray:
    p = xyz.reshape(3, -1)[:, valid.reshape(-1) != 0]
    dx, dy = p[0] - origin[0], p[1] - origin[1]
    r = np.hypot(dx, dy)
    keep = r < range_m
    n_bins = int(math.ceil(range_m / bin_m))
    s = (
        ((np.arctan2(dy[keep], dx[keep]) + math.pi) * sectors / (2 * math.pi))
        .astype(np.int64)
        .clip(0, sectors - 1)
    )
    cell = s * n_bins + (r[keep] / bin_m).astype(np.int64)
    minz = np.full(sectors * n_bins, np.inf)
    np.minimum.at(minz, cell, p[2, keep])
    return minz


def timed(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    cpu, wall = [], []
    for _ in range(repeats):
        c0, w0 = time.thread_time(), time.perf_counter()
        fn()
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
    return statistics.median(cpu) * 1e3, statistics.median(wall) * 1e3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args()
    from guard_scenes import FRONT_MOUNT, SETTINGS, Scene, render

    from services.safety import guard

    scene = Scene(
        pitch_rad=math.radians(2.0),
        slope=0.1,
        ramp_x_m=8.0,
        boxes=[
            (5.0, 5.5, -0.3, 0.3, 0.0, 0.6),
            (7.0, 9.0, 2.0, 2.5, 0.0, 2.0),
            (4.0, 4.3, -1.6, -1.3, 0.0, 1.8),
        ],
    )
    xyz, valid = render(scene, columns=2048)
    guard.warm_up()
    result = guard.scan(xyz, valid, FRONT_MOUNT, SETTINGS, 2.5)
    g_cpu, g_wall = timed(lambda: guard.scan(xyz, valid, FRONT_MOUNT, SETTINGS, 2.5), args.repeats)
    b_cpu, b_wall = timed(
        lambda: numpy_binning(
            xyz, valid, FRONT_MOUNT.origin_xy_m, SETTINGS.sectors, SETTINGS.bin_m, SETTINGS.range_m
        ),
        args.repeats,
    )
    load = os.getloadavg()
    print(
        f"frame {valid.shape[0]}x{valid.shape[1]}, {int(valid.sum())} returns, "
        f"{len(result.obstacle_xy)} obstacle returns"
    )
    print(f"guard.scan       cpu {g_cpu:7.2f} ms  wall {g_wall:7.2f} ms  (median of {args.repeats})")
    print(f"numpy binning    cpu {b_cpu:7.2f} ms  wall {b_wall:7.2f} ms  (baseline: binning only)")
    print(f"ratio guard/baseline cpu {g_cpu / b_cpu:.2f}  wall {g_wall / b_wall:.2f}")
    print(f"load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
