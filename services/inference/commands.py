"""`forksense inference` (the service) and `forksense quantize`: the inference area's subcommands.

`inference` hands the service runtime's options (--config, --set, --zenoh-connect, --zenoh-listen) on
to services.inference.service.main. Heavy imports happen inside the handlers.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from node.options import add_service_options, service_argv


def register(subparsers) -> None:
    text = "the inference service: both sensors' Frames -> one batch -> Segmentation per sensor"
    p = subparsers.add_parser("inference", help=text, description=f"{text}.")
    add_service_options(p, "deploy/config/inference.yaml, inference_cpu.yaml")
    p.set_defaults(func=_service)
    p = subparsers.add_parser(
        "segment",
        help="offline segmentation of a recording: one .npz per frame and sensor (+ labels, confidence)",
        description="Preprocess and segment every complete frame of every sensor of RECORDING (.pcap with "
        "its JSON, or .osf) as the live pipeline does. Writes OUT/<sensor>_<NNNNNN>.npz with the arrays of "
        "`forksense preprocess` (x, y, z, range, reflectivity, nx, ny, nz, valid; vehicle frame) plus "
        "labels (uint8 class ids) and confidence (float32), and OUT/segment.json; --rrd also "
        "OUT/segment.rrd (open it with `rerun OUT/segment.rrd`). Exit 2 with one line for a recording it "
        "cannot segment.",
    )
    p.add_argument("path", type=Path, metavar="RECORDING")
    p.add_argument("--out", type=Path, required=True, metavar="DIR")
    p.add_argument(
        "--mounts", type=Path, default=None, help="sensor mounts YAML (default deploy/config/mounts.yaml)"
    )
    p.add_argument("--model", type=Path, default=None, metavar="M.onnx", help="default: the shipped model")
    p.add_argument("--sensor", help="names for the recording's sensors in its order, e.g. front,rear_down")
    p.add_argument("--rrd", action="store_true", help="also write OUT/segment.rrd (rerun)")
    p.add_argument("--meta", help="metadata JSON of a pcap, if not beside it")
    p.set_defaults(func=_segment)

    p = subparsers.add_parser(
        "quantize",
        help="static INT8 quantisation (QDQ, per-channel) of a model, calibrated on real inputs",
        description="Quantise MODEL.onnx to INT8 with ONNX Runtime, calibrated on frames of DATA (a "
        "SemanticKITTI-layout folder such as `forksense sim generate` writes, or .npz files of "
        "`forksense preprocess`); writes OUT and its model card, and compares INT8 with fp32 on held-out "
        "frames.",
    )
    p.add_argument("model", type=Path, metavar="MODEL.onnx")
    p.add_argument("--calib", type=Path, required=True, metavar="DATA", help="calibration data folder")
    p.add_argument("--out", type=Path, required=True, metavar="MODEL_int8.onnx")
    p.add_argument("--frames", type=int, default=16, help="calibration frames (default 16)")
    p.add_argument("--holdout", type=int, default=8, help="held-out frames for the comparison (default 8)")
    p.add_argument(
        "--heldout-data",
        type=Path,
        metavar="DATA2",
        help="take the held-out frames from here (e.g. a test split)",
    )
    p.add_argument("--method", choices=("minmax", "percentile", "entropy"), default="minmax")
    p.add_argument("--json", action="store_true", help="print the comparison as one JSON object")
    p.set_defaults(func=_quantize)


def _segment(args) -> int:
    from tqdm import tqdm

    from forksense.lidar.mounts import DEFAULT_MOUNTS_FILE
    from services.inference.offline import SegmentError, segment_recording

    names = [n for n in args.sensor.split(",") if n] if args.sensor else None
    writer = None
    try:
        if args.rrd:
            from services.inference.segment_rrd import RrdWriter

            writer = RrdWriter(args.out / "segment.rrd")
        with tqdm(desc="segment", unit="frame", file=sys.stderr) as bar:
            result = segment_recording(
                args.path, args.out, args.mounts or DEFAULT_MOUNTS_FILE, args.model, names, args.meta,
                on_frame=writer, progress=bar.update,
            )  # fmt: skip
    except (SegmentError, OSError) as exc:
        print(f"forksense segment: {exc}", file=sys.stderr)
        return 2
    finally:
        if writer is not None:
            writer.close()
    frames = ", ".join(f"{k} {v}" for k, v in result.frames.items())
    total = sum(result.frames.values())
    print(f"wrote {total} frames ({frames}) to {args.out}; see {args.out / 'segment.json'}")
    if writer is not None:
        print(f"rerun recording: {writer.path} (rerun {writer.path})")
    return 0


def _service(args: argparse.Namespace) -> int:
    from services.inference.service import main

    return main(service_argv(args))


def _quantize(args: argparse.Namespace) -> int:
    import logging

    from forksense.contracts.modelcard import card_path
    from services.inference.quantize import QuantizeError, quantize

    logging.basicConfig(level=logging.INFO, format="%(levelname).1s %(message)s", stream=sys.stderr)
    if args.frames < 1 or args.holdout < 1:
        print("forksense quantize: --frames and --holdout must be at least 1", file=sys.stderr)
        return 2
    try:
        metrics = quantize(
            args.model, args.calib, args.out, args.frames, args.holdout, args.method, args.heldout_data
        )
    except QuantizeError as exc:
        print(f"forksense quantize: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(metrics, sort_keys=True))
    else:
        print(f"wrote {args.out} and {card_path(args.out).name}")
        for key, value in sorted(metrics.items()):
            print(f"  {key}: {value:.2f}")
    return 0
