"""Benchmark: ONNX Runtime time of the segmentation model on this machine, against a baseline, side by side.

    .venv/bin/python bench/bench_models.py [--model models/shipped/X.onnx] [--baseline shufflenet_s]

Runs the shipped model (or --model) and a baseline network of the same input size (default the
paper's ShuffleNet (s), random weights, exported to a temporary ONNX file) alternately on the same
random input, at batch 1 and batch 2 (the dual-sensor inference), and prints the median and p90 of
each and the ratio model / baseline. Numbers are for this machine only; no thresholds are asserted.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _session(path: Path, threads: int):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def _baseline_onnx(backbone: str, height: int, width: int, out: Path) -> Path:
    import torch

    from models.export import export_onnx
    from models.network import SegmentationNet

    torch.manual_seed(0)
    export_onnx(SegmentationNet(backbone, 10), out, height, width)
    return out


def _time(session, x: np.ndarray) -> float:
    t0 = time.perf_counter()
    session.run(None, {"input": x})
    return 1000.0 * (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    from forksense.contracts.modelcard import ModelCard, card_path
    from models.evaluate import shipped_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--baseline", default="shufflenet_s", help="a backbone of models/network.py")
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    model = args.model or shipped_model()
    spec = ModelCard.load(card_path(model)).input
    with tempfile.TemporaryDirectory() as tmp:
        base = _baseline_onnx(args.baseline, spec.height, spec.width, Path(tmp) / "baseline.onnx")
        sessions = {
            model.name: _session(model, args.threads),
            f"{args.baseline} (baseline)": _session(base, args.threads),
        }
        rng = np.random.default_rng(0)
        size = f"{spec.height}x{spec.width}"
        print(f"ONNX Runtime CPU, {args.threads} threads, input {size}, {args.runs} runs each")
        for batch in (1, 2):
            x = rng.standard_normal((batch, 8, spec.height, spec.width)).astype(np.float32)
            times = {name: [] for name in sessions}
            for s in sessions.values():
                _time(s, x)  # warm-up
            for _ in range(args.runs):
                for name, s in sessions.items():  # alternate so that load from others hits both alike
                    times[name].append(_time(s, x))
            med = {n: float(np.median(t)) for n, t in times.items()}
            for name, t in times.items():
                p90 = np.percentile(t, 90)
                print(f"  batch {batch}  {name:<32} median {med[name]:7.1f} ms   p90 {p90:7.1f} ms")
            a, b = med.values()
            print(f"  batch {batch}  ratio model / baseline = {a / b:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
