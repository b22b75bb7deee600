"""Benchmark of the inference stage on this machine (prints medians, p99 and ratios; asserts nothing).

Model: the shipped one (models/shipped/*.onnx) if present, else the paper's network from
models/network.py (default backbone shufflenet_s = ShuffleNetV2 x0.5, random weights) exported at
opset 17, else a tiny conv net; the first line says which. Measured side by side in one process:

1. one batch of 2 vs two batches of 1 (the batching gain of pairing both sensors);
2. ONNX Runtime vs PyTorch eager on the same weights (when the torch module is at hand);
3. the service's own work around session.run: decoding the two Frames, pairing, stacking,
   postprocessing and building + serialising the two Segmentations, as a share of the model time
   (target <= 5 %);
4. INT8 (static QDQ, `forksense quantize`) vs fp32;
5. OpenVINO (fp32, bf16: services/inference/openvino_backend.py) vs ONNX Runtime fp32, with the label
   agreement and the precision OpenVINO really ran (bf16 falls back to fp32 on a CPU without bf16 units).

The load average is printed at the start and the end.

Usage: .venv/bin/python bench/bench_inference.py [--runs 10] [--threads 2] [--backbone shufflenet_s]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from forksense.contracts.modelcard import InputSpec, ModelCard, card_path  # noqa: E402
from forksense.paths import SHIPPED_MODELS_DIR as SHIPPED_DIR
from services.inference.config import RuntimeConfig, SessionTuning  # noqa: E402
from services.inference.runtime import InferenceRuntime  # noqa: E402


def timed(fn: Callable[[], object], runs: int, warmup: int = 1) -> np.ndarray:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(runs):
        t0 = time.perf_counter_ns()
        fn()
        out.append((time.perf_counter_ns() - t0) / 1e6)
    return np.array(out)


def interleaved(
    fa: Callable[[], object], fb: Callable[[], object], runs: int
) -> tuple[np.ndarray, np.ndarray]:
    """A and B timed alternately (ABAB...), so that load from other processes hits both alike."""
    fa(), fb()
    a, b = [], []
    for _ in range(runs):
        for fn, out in ((fa, a), (fb, b)):
            t0 = time.perf_counter_ns()
            fn()
            out.append((time.perf_counter_ns() - t0) / 1e6)
    return np.array(a), np.array(b)


def show(name: str, ms: np.ndarray) -> float:
    med = float(np.median(ms))
    print(f"  {name:<46} median {med:9.2f} ms   p99 {np.percentile(ms, 99):9.2f} ms   (n={len(ms)})")
    return med


def export_torch(net, spec: InputSpec, path: Path, name: str) -> Path:
    from models.export import export_with_card

    return export_with_card(net, path, spec, name)


def pick_model(tmp: Path, backbone: str, spec: InputSpec, given: Path | None = None):
    """(onnx path, torch module or None, description)."""
    if given is not None:
        return given, None, f"given model {given}"
    shipped = sorted(p for p in SHIPPED_DIR.glob("*.onnx") if not p.stem.endswith("_int8"))
    if shipped:
        return shipped[0], None, f"shipped model {shipped[0].name}"
    import torch

    try:
        from models.network import SegmentationNet

        net = SegmentationNet(backbone=backbone, num_classes=10).eval()
        what = f"models/network.py SegmentationNet({backbone}), random weights, exported here"
    except ImportError:
        from torch import nn

        net = nn.Sequential(nn.Conv2d(8, 16, 3, padding=1), nn.ReLU(), nn.Conv2d(16, 10, 1)).eval()
        what = "tiny fixture conv net (models/network.py absent)"
    with torch.no_grad():
        path = export_torch(net, spec, tmp / f"{backbone}.onnx", backbone)
    return path, net, what


def make_frame(sensor: str, stamp_ns: int, spec: InputSpec, rng):
    from forksense.contracts.codec import to_tensor
    from forksense.contracts.messages import Frame, Header

    h, w = spec.height, spec.width
    f = Frame(header=Header(stamp_ns=stamp_ns, valid=True, frame_id="vehicle"), sensor=sensor)
    to_tensor(rng.normal(size=(len(spec.channels), h, w)).astype(np.float32), f.input)
    to_tensor((rng.random((h, w)) > 0.2).astype(np.uint8), f.valid_mask)
    to_tensor(rng.normal(0, 10, (3, h, w)).astype(np.float32), f.xyz_m)
    f.input_spec_sha256 = spec.sha256()
    return f.SerializeToString()


def bench_batching(rt: InferenceRuntime, runs: int) -> float:
    x = np.random.default_rng(0).normal(size=(2, *rt.input_shape)).astype(np.float32)
    print("1. batching (ORT, I/O binding on, interleaved)")
    a, b = interleaved(lambda: rt.run(x), lambda: (rt.run(x[:1]), rt.run(x[1:])), runs)
    two = show("one batch of 2", a)
    ones = show("two batches of 1", b)
    print(f"  -> batching gain (2 x batch 1) / (batch 2) = {ones / two:.2f}")
    return two


def bench_torch(rt: InferenceRuntime, net, runs: int, threads: int, ort_ms: float) -> None:
    print("2. ONNX Runtime vs PyTorch eager, batch of 2")
    if net is None:
        print("  skipped: the shipped model has no torch module here")
        return
    import torch

    torch.set_num_threads(threads)
    x = np.random.default_rng(0).normal(size=(2, *rt.input_shape)).astype(np.float32)
    xt = torch.from_numpy(x)
    from services.inference.postprocess import classify_batch

    with torch.inference_mode():
        agree = float((classify_batch(net(xt).numpy())[0] == rt.run(x)[0]).mean() * 100)
        t = show("PyTorch eager (inference_mode), logits only", timed(lambda: net(xt), runs, warmup=2))
    print(f"  -> ORT speed-up torch / ORT = {t / ort_ms:.2f}   (label agreement torch vs ORT {agree:.3f} %)")


def bench_overhead(rt: InferenceRuntime, spec: InputSpec, runs: int, cfg: RuntimeConfig) -> None:
    from forksense.contracts.codec import decode
    from forksense.contracts.messages import Frame
    from services.inference.pairing import MS, Pairer, PairingConfig
    from services.inference.postprocess import BatchRunner
    from services.inference.service import segmentation, unpack

    print("3. service overhead around session.run (batch of 2)")
    rng = np.random.default_rng(1)
    payloads = [make_frame(s, 10**9, spec, rng) for s in ("front", "rear_down")]
    frames = [decode(Frame, p) for p in payloads]
    runner = BatchRunner(rt.run)
    step = {"n": 0}

    items = [unpack(f, rt.input_shape) for f in frames]
    pairer = Pairer(PairingConfig())

    def pair():
        step["n"] += 1
        for f, item in zip(frames, items, strict=True):
            pairer.offer(f.sensor, f.header.stamp_ns + step["n"] * 100 * MS, 0, item)
        return pairer.poll(0)

    def build(batch, outcome):
        for p, r in zip(batch.frames, outcome.results, strict=True):
            segmentation(p.item, p.sensor, r, outcome, 0, batch, rt.info.sha256).SerializeToString()

    batch = pair()
    items = [p.item for p in batch.frames]
    args = ([i.input for i in items], [i.valid_mask for i in items], [i.xyz_m for i in items])
    outcome = runner(*args)
    dec = show(
        "decode 2 Frames (runtime, not the service's own)",
        timed(lambda: [decode(Frame, p) for p in payloads], runs),
    )
    t_unpack = show(
        "unpack 2 Frames (codec.from_tensor)",
        timed(lambda: [unpack(f, rt.input_shape) for f in frames], runs),
    )
    t_pair = show("pairing (2 offers + poll)", timed(pair, runs))
    totals, models = [], []
    for _ in range(runs):
        o = runner(*args)
        totals.append(o.total_ms)
        models.append(o.inference_ms)
    t_model = show("session.run inside BatchRunner", np.array(models))
    t_stackpost = show("stack + postprocess (BatchRunner - run)", np.array(totals) - np.array(models))
    t_build = show("2 Segmentations built + serialised", timed(lambda: build(batch, outcome), runs))
    own = t_unpack + t_pair + t_stackpost + t_build
    share = 100 * own / t_model
    print(f"  -> service's own work {own:.2f} ms = {share:.1f} % of the model time (target <= 5 %);")
    print(f"     with Frame decoding {100 * (own + dec) / t_model:.1f} %")
    plain = InferenceRuntime(cfg.model_copy(update={"fused_postprocess": False}), spec)
    x = runner._stack(args[0]).copy()
    a, b = interleaved(lambda: rt.run(x), lambda: plain.run(x), runs)
    fused = show("session.run, argmax+confidence in the graph", a)
    unfused = show("session.run + numpy argmax+confidence", b)
    print(f"  -> argmax/confidence in numpy costs {unfused - fused:.1f} ms more per batch than in the graph")


def bench_int8(
    fp32: Path,
    rt: InferenceRuntime,
    spec: InputSpec,
    cfg: RuntimeConfig,
    runs: int,
    tmp: Path,
    data: Path | None,
):
    from services.inference.quantize import quantize

    print("4. INT8 (static QDQ, per-channel) vs fp32, batch of 2")
    calib = data or tmp / "calib"
    if data is None:  # timing only: random planes in the preprocessed layout
        calib.mkdir()
        rng = np.random.default_rng(2)
        h, w = spec.height, spec.width
        for i in range(6):
            valid = rng.random((h, w)) > 0.2
            planes = {
                n: (rng.normal(size=(h, w)) * valid).astype(np.float32)
                for n in ("x", "y", "z", "range", "reflectivity", "nx", "ny", "nz")
            }
            np.savez(calib / f"{i}.npz", valid=valid, **planes)
    t0 = time.perf_counter()
    metrics = quantize(
        fp32, calib, tmp / "int8.onnx", calib_frames=8 if data else 4, holdout_frames=4 if data else 2
    )
    held = ", ".join(f"{k} {v:.2f}" for k, v in sorted(metrics.items()))
    source = "data" if data else "random planes"
    print(f"  quantised in {time.perf_counter() - t0:.1f} s; held out ({source}): {held}")
    rt8 = InferenceRuntime(cfg.model_copy(update={"model_path": tmp / "int8.onnx"}), spec)
    x = np.random.default_rng(0).normal(size=(2, *rt.input_shape)).astype(np.float32)
    a, b = interleaved(lambda: rt.run(x), lambda: rt8.run(x), runs)
    f32 = show("fp32", a)
    i8 = show("int8", b)
    print(f"  -> INT8 speed-up fp32 / int8 = {f32 / i8:.2f}")


def bench_openvino(
    rt: InferenceRuntime, spec: InputSpec, cfg: RuntimeConfig, runs: int, threads: int
) -> None:
    from services.inference.config import OpenVinoSettings

    print("5. OpenVINO vs ONNX Runtime fp32, batch of 2 (service runtime, postprocess fused)")
    x = np.random.default_rng(0).normal(size=(2, *rt.input_shape)).astype(np.float32)
    ref = rt.run(x)[0].copy()
    for precision in ("fp32", "bf16"):
        ov_cfg = cfg.model_copy(
            update={"backend": "openvino", "openvino": OpenVinoSettings(precision=precision, threads=threads)}
        )
        ov = InferenceRuntime(ov_cfg, spec)
        agree = 100.0 * float((ov.run(x)[0] == ref).mean())
        ran = ov._ov.effective_precision if ov._ov is not None else "?"
        a, b = interleaved(lambda: rt.run(x), lambda ov=ov: ov.run(x), runs)
        t_ort = show("ONNX Runtime fp32", a)
        t_ov = show(f"OpenVINO {precision} (ran {ran})", b)
        print(
            f"  -> ORT / OpenVINO {precision} = {t_ort / t_ov:.2f}; labels equal to ORT fp32 on {agree:.3f} %"
        )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2, help="intra-op threads (and torch threads)")
    ap.add_argument("--backbone", default="shufflenet_s")
    ap.add_argument(
        "--model", type=Path, help="an ONNX model with its card (default: shipped, else exported)"
    )
    ap.add_argument("--calib", type=Path, help="calibration data for INT8 (default: random planes)")
    ap.add_argument("--height", type=int, default=128)
    ap.add_argument("--width", type=int, default=2048)
    ap.add_argument("--skip", action="append", default=[], choices=("torch", "overhead", "int8", "openvino"))
    args = ap.parse_args()
    spec = InputSpec(height=args.height, width=args.width)
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        path, net, what = pick_model(tmp, args.backbone, spec, args.model)
        spec = ModelCard.load(card_path(path)).input
        cfg = RuntimeConfig(
            model_path=path,
            providers=("CPUExecutionProvider",),
            warmup_runs=1,
            tuning=SessionTuning(intra_op_threads=args.threads),
        )
        rt = InferenceRuntime(cfg, spec)
        print(f"load average at the start: {os.getloadavg()[0]:.1f} (1 min), {os.cpu_count()} CPUs")
        print(
            f"model: {what}; input {spec.height}x{spec.width}; {args.threads} intra-op threads; "
            f"providers {', '.join(rt.info.providers)}"
        )
        two = bench_batching(rt, args.runs)
        print(f"  -> dual inference {two:.1f} ms vs goal 100 ms: {'met' if two <= 100 else 'NOT met'}")
        if "torch" not in args.skip:
            bench_torch(rt, net, args.runs, args.threads, two)
        if "overhead" not in args.skip:
            bench_overhead(rt, spec, args.runs, cfg)
        if "int8" not in args.skip:
            bench_int8(path, rt, spec, cfg, args.runs, tmp, args.calib)
        if "openvino" not in args.skip:
            bench_openvino(rt, spec, cfg, args.runs, args.threads)
    print(f"load average at the end: {os.getloadavg()[0]:.1f} (1 min), {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
