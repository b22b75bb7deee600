"""Cost of one safety decision with 2 x 262,144 labelled points (target <= 5 ms on one core).

Prints the median over repeats of decide() on synthetic yard-like clouds (most points on the ground and
far away, a few near the path), beside a baseline of the same call on empty clouds, and the ratio, twice:
"cached", the same Segmentation decided again (the 50 Hz loop between two messages: the per-message work,
validity and prefilter, is memoised on the SensorInput), and "new msg", a new SensorInput for the same
arrays every call (the cycle a Segmentation of every sensor has just arrived in).
Run: .venv/bin/python bench/bench_safety.py [--repeats N]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time

import numpy as np


def cloud(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A yard as a roof-mounted OS0-128 sees it: half ground rings (dense near the truck), structures
    at 5-50 m, 10 % clutter within 10 m; no returns from the truck's own body (x -0.7..2.9, |y| < 0.7)."""
    from forksense.contracts.classes import class_id

    kind = rng.choice(3, size=n, p=[0.5, 0.4, 0.1])
    r = np.select(
        [kind == 0, kind == 1],
        [np.exp(rng.uniform(np.log(2.0), np.log(40.0), n)), rng.uniform(5.0, 50.0, n)],
        rng.uniform(1.0, 10.0, n),
    )
    az = rng.uniform(-np.pi, np.pi, n)
    z = np.where(kind == 0, rng.normal(0.0, 0.02, n), rng.uniform(0.0, 4.0, n))
    x, y = r * np.cos(az) + 1.1, r * np.sin(az)  # sensor above the truck's centre
    body = (x > -0.7) & (x < 2.9) & (np.abs(y) < 0.7)
    x[body] += 4.0
    pts = np.stack([x, y, z], axis=1).astype(np.float32)
    labels = np.select(
        [kind == 0, kind == 1],
        [class_id("driveable_ground"), class_id("building")],
        class_id("object"),
    ).astype(np.uint8)
    conf = rng.uniform(0.3, 1.0, n).astype(np.float16)
    return pts, labels, conf


def main() -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--points", type=int, default=262_144)
    args = parser.parse_args()

    from forksense.can.dbc import Direction
    from services.safety import policy
    from services.safety.config import SafetyLimits

    limits = SafetyLimits()
    rng = np.random.default_rng(0)
    now = 10_000_000_000

    def inputs(n: int, speed: float, steer: float, direction: Direction) -> policy.Inputs:
        sensors = {}
        for name in limits.sensors:
            pts, labels, conf = cloud(rng, n)
            sensors[name] = policy.SensorInput(pts, labels, conf, now - 50_000_000, True)
        vehicle = policy.VehicleInput(speed, steer, direction, now - 5_000_000, True)
        return policy.Inputs(sensors=sensors, vehicle=vehicle)

    def run(inp: policy.Inputs, fresh: bool = False) -> float:
        times = []
        state = policy.INITIAL_STATE
        for _ in range(args.repeats):
            if fresh:  # a new message object per call: nothing memoised
                sensors = {name: dataclasses.replace(s) for name, s in inp.sensors.items()}
                inp = dataclasses.replace(inp, sensors=sensors)
            t0 = time.perf_counter()
            _, state = policy.decide(inp, state, limits, now)
            times.append(time.perf_counter() - t0)
        return statistics.median(times) * 1e3

    empty = inputs(0, 1.0, 0.0, Direction.FORWARD)
    base, base_new = run(empty), run(empty, fresh=True)
    print(f"baseline (0 points):                     {base:7.3f} ms cached, {base_new:7.3f} ms new msg")
    cases = [
        ("2 x 262k, 2 m/s straight forward", 2.0, 0.0, Direction.FORWARD),
        ("2 x 262k, 1 m/s turning left 0.4 rad", 1.0, 0.4, Direction.FORWARD),
        ("2 x 262k, 0.3 m/s reverse right", 0.3, -0.3, Direction.REVERSE),
        ("2 x 262k, standstill (both directions)", 0.0, 0.0, Direction.STANDSTILL),
    ]
    for label, speed, steer, direction in cases:
        inp = inputs(args.points, speed, steer, direction)
        t, t_new = run(inp), run(inp, fresh=True)
        print(
            f"{label:41s} {t:7.3f} ms cached (x{t / base:.1f} of baseline), "
            f"{t_new:7.3f} ms new msg (x{t_new / base_new:.1f}); target <= 5 ms"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
