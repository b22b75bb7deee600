"""Benchmark: dual inference (batch 2) of the segmentation model per backend, against the paper's network.

    .venv/bin/python bench/bench_models.py [--model models/shipped/X.onnx ...] [--runs 10] [--data DIR]

Every model runs through the inference service's own runtime (services/inference/runtime.py: argmax
and confidence fused into the graph) with ONNX Runtime fp32 and OpenVINO fp32 / bf16, alternately
with the reference, ONNX Runtime fp32 of the paper's ShuffleNet (s) (random weights, exported here at
the same input size), all on the same batch of 2 (both sensors). Printed: median and p90 per backend,
the ratio to the reference's median in the same run, the label agreement of each backend with the
same model under ONNX Runtime fp32 (on scans of --data, preprocessed as the service does, else on
random input), and the load average before and after. No thresholds are asserted.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

BACKENDS = (("onnxruntime", "fp32"), ("openvino", "fp32"), ("openvino", "bf16"))


def reference_model(spec, tmp: Path, backbone: str) -> Path:
    """The paper's network with random weights, exported with a card for `spec`."""
    import torch

    from forksense.contracts.modelcard import ModelCard, card_path, file_sha256
    from models.export import export_onnx
    from models.network import SegmentationNet

    torch.manual_seed(0)
    path = tmp / f"{backbone}.onnx"
    export_onnx(SegmentationNet(backbone, 10), path, spec.height, spec.width)
    ModelCard(name=path.stem, backbone=backbone, onnx_sha256=file_sha256(path), input=spec).save(
        card_path(path)
    )
    return path


def runtime(path: Path, backend: str, precision: str, threads: int):
    from forksense.contracts.modelcard import ModelCard, card_path
    from services.inference.config import OpenVinoSettings, RuntimeConfig, SessionTuning
    from services.inference.runtime import InferenceRuntime

    cfg = RuntimeConfig(
        model_path=path,
        providers=("CPUExecutionProvider",),
        backend=backend,
        openvino=OpenVinoSettings(precision=precision, threads=threads),
        tuning=SessionTuning(intra_op_threads=threads),
        warmup_runs=1,
    )
    return InferenceRuntime(cfg, ModelCard.load(card_path(path)).input)


def batch_for(spec, data: Path | None) -> np.ndarray:
    """Two scans of `data` packed for spec (the first front and rear sequences), else random input."""
    if data is None:
        return (
            np.random.default_rng(0)
            .standard_normal((2, len(spec.channels), spec.height, spec.width))
            .astype(np.float32)
        )
    from forksense.lidar.kitti import KittiDataset
    from forksense.lidar.preprocessing import pack, preprocess_points
    from models.data import normals_settings

    ds = KittiDataset(data, require_labels=False)
    frames = [ds.read(i) for i in (0, len(ds) - 1)]
    return np.stack(
        [
            pack(preprocess_points(f.xyz_m, f.reflectivity, f.extrinsics, **normals_settings(spec)), spec)
            for f in frames
        ]
    )


def interleaved(fns: dict, runs: int) -> dict[str, list[float]]:
    times: dict[str, list[float]] = {k: [] for k in fns}
    for fn in fns.values():
        fn()
    for _ in range(runs):
        for name, fn in fns.items():  # alternate so that load from others hits every entry alike
            t0 = time.perf_counter()
            fn()
            times[name].append(1000.0 * (time.perf_counter() - t0))
    return times


def main(argv: list[str] | None = None) -> int:
    from forksense.contracts.modelcard import ModelCard, card_path
    from models.evaluate import shipped_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, nargs="+", default=None, help="default: the shipped model")
    ap.add_argument("--baseline", default="shufflenet_s", help="the reference backbone (models/network.py)")
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--data", type=Path, default=None, help="SemanticKITTI-layout folder for the agreement")
    args = ap.parse_args(argv)
    models = args.model or [shipped_model()]
    spec = ModelCard.load(card_path(models[0])).input
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        ref = runtime(reference_model(spec, Path(tmp), args.baseline), "onnxruntime", "fp32", args.threads)
        x = batch_for(spec, args.data)
        fns = {f"{args.baseline} (reference) onnxruntime fp32": lambda: ref.run(x)}
        agreement = {}
        for m in models:
            runs = {f"{m.name} {b} {p}": runtime(m, b, p, args.threads) for b, p in BACKENDS}
            base = next(iter(runs.values())).run(x)[0].copy()
            for name, rt in list(runs.items()):
                agree = 100.0 * float((rt.run(x)[0] == base).mean())
                ov = getattr(rt, "_ov", None)
                if ov is not None and ov.effective_precision != name.rsplit(" ", 1)[1]:
                    name = f"{name} (runs {ov.effective_precision})"  # e.g. no bf16 on this CPU
                agreement[name] = agree
                fns[name] = (lambda r: lambda: r.run(x))(rt)
        times = interleaved(fns, args.runs)
    load_after = os.getloadavg()
    ref_med = float(np.median(next(iter(times.values()))))
    print(
        f"dual inference, batch 2 x {spec.height} x {spec.width}, {args.threads} threads, "
        f"{args.runs} runs each"
    )
    print(
        f"input: {'scans of ' + str(args.data) if args.data else 'random'}; load average before "
        f"{load_before[0]:.1f}, after {load_after[0]:.1f} (1 min), {os.cpu_count()} CPUs"
    )
    for name, t in times.items():
        med = float(np.median(t))
        agree = f"   labels = ORT fp32 {agreement[name]:7.3f} %" if name in agreement else ""
        print(
            f"  {name:<52} median {med:8.1f} ms   p90 {np.percentile(t, 90):8.1f} ms   "
            f"ratio {med / ref_med:5.3f}{agree}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
