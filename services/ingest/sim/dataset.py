"""`forksense sim generate`: a labelled synthetic dataset in SemanticKITTI layout.

Layout (through forksense/lidar/kitti.py):

    OUT/dataset.yaml                      label map (forksense ids) with split {train, valid, test}
    OUT/sequences/SS/velodyne/NNNNNN.bin  H*W points, destaggered image row-major, sensor frame
    OUT/sequences/SS/labels/NNNNNN.label  class id (low 16 bits) | instance id << 16
    OUT/sequences/SS/forksense.json       height, width, sensor, extrinsics, run, split, Ouster metadata
    OUT/sequences/SS/times.txt            scenario time of each frame (s); runs start at a random point
    OUT/sequences/SS/poses.txt            sensor -> yard pose per frame (KITTI: 12 numbers, 3x4 row-major)
    OUT/sequences/SS/sim.json             how it was made: seeds, scenario, mount, frame period
    OUT/osf/run_RR.osf                    (--osf) both sensors' staggered frames with label fields

Run r and sensor k (index in the configured sensor list: 0 = front, 1 = rear_down) go to sequence
S * r + k (S sensors configured, so 2r + k by default). The last ~20 % of the runs are the test split;
train and test yards come from different layout seeds (disjoint layouts). Same seed, same bytes.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forksense.lidar import kitti
from forksense.scenario import Scenario, YardSpec
from services.ingest.sim.simulator import SimConfig, YardSimulator

TEST_FRACTION = 0.2


@dataclass(frozen=True)
class RunPlan:
    run: int
    split: str  # "train" | "test"
    layout_seed: int  # fixes the yard
    sim_seed: int  # fixes the noise
    start_fraction: float  # where along its route the run starts (0: the beginning)


def plan_runs(n_runs: int, seed: int) -> list[RunPlan]:
    """Which runs are train / test and their seeds; test layouts never repeat a train layout."""
    n_test = 0 if n_runs < 2 else max(1, round(n_runs * TEST_FRACTION))
    plans = []
    for r in range(n_runs):
        split = "test" if r >= n_runs - n_test else "train"
        tag = 1 if split == "test" else 0  # different seed streams for train and test yards
        layout, noise, start = np.random.SeedSequence([seed, tag, r]).generate_state(3)
        fraction = float(start) / 2**32
        plans.append(RunPlan(r, split, int(layout) & 0x7FFFFFFF, int(noise) & 0x7FFFFFFF, fraction))
    train = {p.layout_seed for p in plans if p.split == "train"}
    assert not any(p.layout_seed in train for p in plans if p.split == "test")
    return plans


def sequence_id(run: int, sensor_index: int, n_sensors: int) -> int:
    return n_sensors * run + sensor_index


def generate(
    out: Path,
    n_runs: int,
    n_frames: int,
    seed: int,
    config: SimConfig,
    sensors: list[str] | None = None,
    frame_period_s: float = 0.5,
    osf: bool = False,
    progress: bool = True,
) -> dict:
    """Write the dataset; returns a summary (sequences per split, frames written)."""
    from tqdm import tqdm

    chosen = sensors or [m.sensor_id for m in config.sensors]
    all_ids = [m.sensor_id for m in config.sensors]
    unknown = [s for s in chosen if s not in all_ids]
    if unknown:
        raise ValueError(f"unknown sensor(s) {unknown}; configured: {all_ids}")
    plans = plan_runs(n_runs, seed)
    split: dict[str, list[int]] = {"train": [], "valid": [], "test": []}
    bar = tqdm(total=n_runs * n_frames * len(chosen), unit="scan", disable=not progress)
    for plan in plans:
        sim = YardSimulator(config, plan.sim_seed, _run_scenario(plan))
        seqs = {s: sequence_id(plan.run, all_ids.index(s), len(all_ids)) for s in chosen}
        times = frame_times(sim, plan, n_frames, frame_period_s)
        for sid, seq in seqs.items():
            split[plan.split].append(seq)
            _write_sequence_files(out, sim, sid, seq, plan, times, frame_period_s)
        osf_writer = _osf_writer(out, plan, sim, chosen) if osf else None
        for i, t_s in enumerate(times):
            for k, sid in enumerate(chosen):
                scan = sim.render(sid, t_s=t_s)
                write_frame(out, seqs[sid], i, sim, scan)
                if osf_writer is not None:
                    osf_writer.write(k, scan)
                bar.update(1)
        if osf_writer is not None:
            osf_writer.close()
    bar.close()
    kitti.write_dataset_yaml(out, split)
    return {"split": split, "scans": n_runs * n_frames * len(chosen), "out": str(out)}


def _run_scenario(plan: RunPlan) -> Scenario:
    return Scenario(name=f"run-{plan.run:02d}-{plan.split}", yard=YardSpec(seed=plan.layout_seed))


def write_frame(out: Path, seq: int, index: int, sim: YardSimulator, scan) -> None:
    """One scan: XYZLut of the range image, destaggered, in the sensor frame."""
    from ouster.sdk import core

    info, lut = _info(sim, scan.sensor)
    xyz = lut(scan.range_mm).astype(np.float32)
    d = lambda img: core.destagger(info, np.ascontiguousarray(img))  # noqa: E731
    kitti.write_scan(out, seq, index, d(xyz), d(scan.reflectivity), d(scan.labels), d(scan.instances))


_INFO_CACHE: dict[str, tuple] = {}


def _info(sim: YardSimulator, sensor_id: str):
    from ouster.sdk import core

    meta = sim.metadata[sensor_id]
    if meta not in _INFO_CACHE:
        if len(_INFO_CACHE) > 8:
            _INFO_CACHE.clear()  # keep it small across many runs
        info = core.SensorInfo(meta)
        _INFO_CACHE[meta] = (info, core.XYZLut(info))  # building the LUT costs more than using it
    return _INFO_CACHE[meta]


def frame_times(sim: YardSimulator, plan: RunPlan, n_frames: int, period_s: float) -> list[float]:
    """Scenario times of a run's frames: a random start along the route, so runs do not all begin
    at the same end of the yard, while the frames still fit before the route ends."""
    route = sim.yard.route
    drive_s = route.length_m() / max(route.planned_speed_mps, 1e-6)
    t0 = plan.start_fraction * max(0.0, drive_s - n_frames * period_s)
    return [round(t0 + i * period_s, 3) for i in range(n_frames)]


def _write_sequence_files(out, sim: YardSimulator, sid, seq, plan: RunPlan, times, period_s) -> None:
    sensor = sim.sensors[sid]
    kitti.write_sequence_meta(out, seq, sid, sim.metadata[sid], sensor.extrinsics, plan.run, plan.split)
    seq_dir = kitti.sequence_dir(out, seq)
    (seq_dir / "times.txt").write_text("".join(f"{t:.6f}\n" for t in times))
    poses = [sim.sensor_to_yard(sid, sim.truck_pose_at(t))[:3].reshape(-1) for t in times]
    (seq_dir / "poses.txt").write_text("".join(" ".join(f"{v:.9e}" for v in p) + "\n" for p in poses))
    info = {
        "run": plan.run,
        "split": plan.split,
        "layout_seed": plan.layout_seed,
        "sim_seed": plan.sim_seed,
        "frame_period_s": period_s,
        "mount": sensor.mount.model_dump(),
        "scenario": sim.scenario.model_dump(mode="json"),
        "route": sim.yard.route.model_dump(mode="json"),
        "config": sim.config.model_dump(mode="json"),
    }
    (seq_dir / "sim.json").write_text(json.dumps(info, indent=1))


def _osf_writer(out: Path, plan: RunPlan, sim: YardSimulator, chosen: list[str]):
    from forksense.lidar.ouster_io import OsfWriter

    return OsfWriter(Path(out) / "osf" / f"run_{plan.run:02d}.osf", [sim.metadata[s] for s in chosen])


def frames_for_duration(duration_s: float, period_s: float) -> int:
    return max(1, math.floor(duration_s / period_s))
