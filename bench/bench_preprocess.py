"""Preprocessing cost per 128 x 2048 scan on one core, against ouster-sdk's own XYZLut + destagger.

    .venv/bin/python bench/bench_preprocess.py [--frames 10000] [--normals forward|scharr] [--meta JSON]

Times, per scan: the whole path (destagger, xyz, vehicle frame, range, normals, packing) and its parts,
median and p99, next to the baseline measured in the same run on the same scan; prints the ratio,
by the wall clock and by the thread's CPU time (which leaves out preemption by other jobs on a shared
machine: the fair cost comparison there).
Then runs --frames scans through the whole path and prints the RSS at the start and the end.
Targets: median <= 3 ms, ratio <= 2, RSS steady.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy loads: one core

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import psutil  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from forksense.contracts.modelcard import InputSpec  # noqa: E402
from forksense.lidar.geometry import SensorGeometry, mount_transform  # noqa: E402
from forksense.lidar.preprocessing import pack, preprocess_ranges  # noqa: E402

SHARED_META = Path(__file__).resolve().parents[2] / "shared" / "data" / "ouster" / "imu_zm_no_lidar_0.json"


def _metadata(path: Path | None) -> str:
    from ouster.sdk import core

    if path is not None:
        return path.read_text()
    if SHARED_META.exists():
        return SHARED_META.read_text()
    print("(no real OS0-128 metadata found: using ouster-sdk's default 2048x10 sensor)")
    return core.SensorInfo.from_default(core.LidarMode._2048x10).to_json_string()


def _scan(h: int, w: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """An outdoor-like scan: about half the pixels sky (no return), smooth ranges elsewhere."""
    rng = np.random.default_rng(seed)
    rows = np.arange(h)[:, None]
    base = np.where(rows > h // 2, 2300 / np.maximum(np.sin(np.deg2rad((rows - h / 2) * 0.7)), 0.05), 15000)
    r = (base + 300 * np.sin(np.arange(w)[None] / 40)).astype(np.uint32)
    r[(rows < h // 2) & (rng.random((h, w)) < 0.9)] = 0  # sky
    r[rng.random((h, w)) < 0.02] = 0  # dropouts
    return r, rng.integers(0, 255, (h, w)).astype(np.uint8)


def _time(fns, n: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """ms per call of each function, wall clock and this thread's CPU time, calls interleaved so that
    load changes hit all of them alike. CPU time leaves out the time other jobs hold the core: on a
    shared machine it is the cost; the wall clock is what a scan waits."""
    wall = np.empty((len(fns), n))
    cpu = np.empty((len(fns), n))
    for i in range(n):
        for k, fn in enumerate(fns):
            c, t = time.thread_time(), time.perf_counter()
            fn()
            wall[k, i] = time.perf_counter() - t
            cpu[k, i] = time.thread_time() - c
    return list(wall * 1000), list(cpu * 1000)


def _row(name: str, ms: np.ndarray, base: float) -> None:
    med = float(np.median(ms))
    print(f"  {name:34s} median {med:7.3f} ms   p99 {np.percentile(ms, 99):7.3f} ms   x{med / base:5.2f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=10_000, help="scans for the RSS run")
    ap.add_argument("--repeats", type=int, default=200, help="scans per timing")
    ap.add_argument("--normals", choices=("forward", "scharr"), default="forward")
    ap.add_argument(
        "--reference", action="store_true", help="also time the numpy + OpenCV path the kernels replaced"
    )
    ap.add_argument("--meta", type=Path, default=None, help="Ouster metadata JSON (default: the OS0-128)")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    from ouster.sdk import core

    meta = _metadata(args.meta)
    info = core.SensorInfo(meta)
    geo = SensorGeometry.from_metadata(meta, mount_transform((1.3, 0.0, 2.3)))
    spec = InputSpec(height=info.h, width=info.w, normals=args.normals)
    r, refl = _scan(info.h, info.w)
    lut = core.XYZLut(info)
    print(f"{info.prod_line} {info.h}x{info.w}, one thread, normals={args.normals}, {args.repeats} repeats")

    def whole():
        return pack(preprocess_ranges(r, refl, geo, normals=args.normals), spec)

    for _ in range(20):  # warm caches, allocator and the lookup
        whole()
        core.destagger(info, lut(r))
    p = preprocess_ranges(r, refl, geo, normals=args.normals)
    fns = [
        lambda: core.destagger(info, lut(r)),
        whole,
        lambda: preprocess_ranges(r, refl, geo, normals=args.normals),
        lambda: pack(p, spec),
    ]
    if args.reference:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "common"))
        import preprocess_reference as ref

        fns.append(lambda: ref.pack(p, spec) + ref.preprocess_ranges(r, refl, geo, normals=args.normals)["x"])
    for clock, times in zip(("wall clock", "thread CPU time"), _time(fns, args.repeats), strict=True):
        base, ours, pre, packed, *old = times
        b = float(np.median(base))
        print(f"{clock}:")
        _row("ouster-sdk XYZLut + destagger", base, b)
        _row("forksense whole (incl. normals, pack)", ours, b)
        _row("  preprocess_ranges (no pack)", pre, b)
        _row("  pack", packed, b)
        if old:
            _row("reference (numpy + OpenCV) whole", old[0], b)
        print(
            f"  ratio whole / ouster-sdk: {np.median(ours) / b:.2f} (target <= 2); "
            f"median {np.median(ours):.2f} ms (target <= 3 ms)"
        )
    proc = psutil.Process()
    rss0 = proc.memory_info().rss
    t0 = time.perf_counter()
    for i in range(args.frames):
        whole()
        if i == 99:
            rss100 = proc.memory_info().rss
    rss1 = proc.memory_info().rss
    print(
        f"RSS over {args.frames} scans: start {rss0 / 2**20:.1f} MiB, after 100 "
        f"{(rss100 if args.frames >= 100 else rss1) / 2**20:.1f} MiB, end {rss1 / 2**20:.1f} MiB "
        f"({(time.perf_counter() - t0) / max(args.frames, 1) * 1000:.2f} ms/scan)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
