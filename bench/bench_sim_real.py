"""Simulated against real Ouster frames, side by side: reflectivity and range histograms, valid-return
share per band of beam rows, and Wasserstein-1 / Kolmogorov-Smirnov distances per channel.

    .venv/bin/python bench/bench_sim_real.py [--data ../shared/data/ouster] [--seeds 3] [--png out.png]

For every recording (.osf, .pcap) in the data folder and every sensor in it: the real frame's statistics
(services/ingest/sim/realism.py: a ground-plane fit splits ground from 0.3-3 m above it; returns under
2 m, mostly the carrying vehicle, are counted apart), then the simulator rendered with that recording's
own metadata, from the real sensor's height and tilt above its ground (so row bands compare), over
`--seeds` procedural yards, without the forklift's own body (the real sensors ride on other vehicles).
Skips with a message where the folder is absent. Saves a PNG of the histograms.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.ingest.sim import realism  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "ouster"


def real_frames(folder: Path):
    """(name, metadata_json, scan, xyz) of every complete frame of every recording in the folder."""
    from forksense.lidar.ouster_io import RecordingError, open_recording, xyz_from_range

    for path in sorted(folder.glob("*.osf")) + sorted(folder.glob("*.pcap")):
        try:
            with open_recording(path) as rec:
                for k, scan in rec:
                    info = rec.sensor_info[k]
                    xyz = xyz_from_range(info, scan.range_mm)
                    yield f"{path.name}[{k}] {info.prod_line}", rec.metadata_json[k], scan, xyz
        except RecordingError as exc:
            print(f"  skipped {path.name}: {exc}")


def sim_stats(meta_json: str, plane, seeds: int) -> list[realism.FrameStats]:
    """Simulated frames with the real sensor's metadata, height and tilt, over a few yards."""
    from ouster.sdk import core

    from services.ingest.sim.simulator import MountSpec, SimConfig, YardSimulator

    mount = realism.mount_from_plane(*plane)
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "meta.json"
        path.write_text(meta_json)
        spec = MountSpec(sensor_id="real", matrix=tuple(tuple(float(v) for v in row) for row in mount))
        cfg = SimConfig(metadata_path=str(path), sensors=(spec,), self_mask_path=None)
        lut = core.XYZLut(core.SensorInfo(meta_json))
        for seed in range(seeds):
            sim = YardSimulator(cfg, 100 + seed)
            for t_s in (2.0, 7.0):
                scan = sim.render("real", t_s=t_s)
                out.append(realism.frame_stats(scan.range_mm, scan.reflectivity, lut(scan.range_mm)))
    return out


def pooled(stats: list[realism.FrameStats]) -> realism.FrameStats:
    refl = {k: np.concatenate([s.refl[k] for s in stats]) for k in stats[0].refl}
    return realism.FrameStats(
        float(np.mean([s.valid_share for s in stats])),
        np.mean([s.band_valid for s in stats], axis=0),
        float(np.mean([s.near_share for s in stats])),
        refl,
        np.concatenate([s.range_m for s in stats]),
        stats[0].plane,
    )


def report(name: str, real: realism.FrameStats, sim: realism.FrameStats) -> dict[str, tuple[float, float]]:
    fmt = lambda a: "/".join(f"{v:.0f}" for v in a)  # noqa: E731
    n, d = real.plane
    print(f"\n{name}: ground normal {np.round(n, 2)} at {d:.2f} m")
    print(f"  {'':22s} {'real':>24s} {'sim':>24s} {'W1':>7s} {'KS':>6s}")
    print(f"  {'valid share':22s} {real.valid_share:24.2f} {sim.valid_share:24.2f}")
    print(f"  {'valid per row band':22s} {fmt(100 * real.band_valid):>24s} {fmt(100 * sim.band_valid):>24s}")
    print(f"  {'returns under 2 m':22s} {real.near_share:24.2f} {sim.near_share:24.2f}")
    dist = {}
    for key in ("all", "ground", "above"):
        a, b = real.refl[key], sim.refl[key]
        dist[key] = (realism.wasserstein(a, b), realism.ks(a, b))
        label = f"reflectivity {key}"
        pa, pb = fmt(realism.percentiles(a)), fmt(realism.percentiles(b))
        print(f"  {label:22s} {pa:>24s} {pb:>24s} {dist[key][0]:7.2f} {dist[key][1]:6.3f}")
    dist["range"] = (realism.wasserstein(real.range_m, sim.range_m), realism.ks(real.range_m, sim.range_m))
    pa, pb = fmt(realism.percentiles(real.range_m)), fmt(realism.percentiles(sim.range_m))
    print(f"  {'range m (>= 2 m)':22s} {pa:>24s} {pb:>24s} {dist['range'][0]:7.2f} {dist['range'][1]:6.3f}")
    return dist


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(rows), 4, figsize=(18, 3.2 * len(rows)), squeeze=False)
    for ax, (name, real, sim) in zip(axes, rows, strict=True):
        for j, key in enumerate(("all", "ground", "above")):
            bins = np.arange(0, 61)
            ax[j].hist(real.refl[key], bins, density=True, alpha=0.5, label="real")
            ax[j].hist(sim.refl[key], bins, density=True, alpha=0.5, label="sim")
            ax[j].set_title(f"{name}\nreflectivity, {key}", fontsize=8)
            ax[j].legend(fontsize=7)
        bins = np.linspace(0, 60, 61)
        ax[3].hist(real.range_m, bins, density=True, alpha=0.5, label="real")
        ax[3].hist(sim.range_m, bins, density=True, alpha=0.5, label="sim")
        ax[3].set_title("range (m), returns >= 2 m", fontsize=8)
        ax[3].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    print(f"\nsaved {path}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--png", type=Path, default=Path("bench_sim_real.png"))
    args = ap.parse_args()
    if not args.data.is_dir():
        print(f"no real recordings at {args.data}: skipped (the bench needs Ouster .osf / .pcap files there)")
        return 0
    print(f"simulator vs real Ouster frames; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    rows, worst = [], {}
    for name, meta, scan, xyz in real_frames(args.data):
        real = realism.frame_stats(scan.range_mm, scan.reflectivity, xyz)
        sim = pooled(sim_stats(meta, real.plane, args.seeds))
        for key, (w1, k) in report(name, real, sim).items():
            worst[key] = max(worst.get(key, (0.0, 0.0)), (w1, k))
        rows.append((name, real, sim))
    if not rows:
        print(f"no readable recording in {args.data}: skipped")
        return 0
    print(
        "\nworst W1 / KS over the recordings: "
        + ", ".join(f"{k} {w:.2f}/{s:.3f}" for k, (w, s) in worst.items())
    )
    plot(rows, args.png)
    return 0


if __name__ == "__main__":
    sys.exit(main())
