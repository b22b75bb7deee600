"""`forksense train | evaluate | export | models`: the model tools on the command line.

Heavy imports (torch, onnxruntime, matplotlib) happen inside the handlers so `forksense --help` stays
fast. Every expected failure (bad config, dataset layout, checkpoint, model file) prints one line
naming the file and returns 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a segmentation model from a YAML config (models/configs/)")
    p.add_argument("config", type=Path)
    p.add_argument("--resume", action="store_true", help="continue from OUT_DIR/last.pt")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar (for log files)")
    p.set_defaults(func=_train)

    p = sub.add_parser("evaluate", help="point-wise mIoU / per-class IoU of a model on a dataset")
    p.add_argument(
        "--model", type=Path, default=None, help=".onnx (with card) or .pt; default: the shipped one"
    )
    p.add_argument("--data", type=Path, required=True, help="SemanticKITTI-layout folder")
    p.add_argument("--split", default="test", help="train / valid / test, or 'all' (default: test)")
    p.add_argument("--max-scans", type=int, default=None)
    p.add_argument("--out", type=Path, default=None, help="write confusion.png, iou.png, result.json here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--threads", type=int, default=2)
    p.set_defaults(func=_evaluate)

    p = sub.add_parser("export", help="export a checkpoint to ONNX (opset 17) with its model card")
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--out", type=Path, required=True, help="FILE.onnx (the card goes beside it)")
    p.add_argument("--height", type=int, default=None)
    p.add_argument("--width", type=int, default=None, help="reference width (default: the training width)")
    p.add_argument(
        "--widths",
        default="512,1024,2048",
        help="comma-separated widths the model takes (dynamic width axis; default %(default)s); "
        "'fixed' for a graph of --width only",
    )
    p.add_argument("--metrics", type=Path, default=None, help="evaluate --json output to put on the card")
    p.set_defaults(func=_export)

    p = sub.add_parser("models", help="the backbones and their parameter counts against the paper")
    p.add_argument("--classes", type=int, default=20, help="head size (the paper's table: 20)")
    p.set_defaults(func=_models)


def _fail(msg: str, command: str) -> int:
    print(f"forksense {command}: {msg}", file=sys.stderr)
    return 2


def _train(args) -> int:
    from models.config import ConfigError, load_config
    from models.data import DataError
    from models.train import CheckpointError, train

    try:
        cfg = load_config(args.config)
        result = train(cfg, resume=args.resume, progress=not args.no_progress)
    except (ConfigError, DataError, CheckpointError) as exc:
        return _fail(str(exc), "train")
    print(json.dumps(result))
    return 0


def _evaluate(args) -> int:
    from models.data import DataError
    from models.evaluate import ModelLoadError, evaluate, load_model, write_plots

    try:
        model = load_model(args.model, args.threads)
        ev = evaluate(model, args.data, None if args.split == "all" else args.split, args.max_scans)
    except (ModelLoadError, DataError) as exc:
        return _fail(str(exc), "evaluate")
    result = ev.result(model.name)
    if args.out:
        write_plots(ev, args.out, model.name)
        (args.out / "result.json").write_text(json.dumps(result, indent=1) + "\n")
    if args.json:
        print(json.dumps(result))
    else:
        _print_result(result)
    return 0


def _print_result(result: dict) -> None:
    print(f"model {result['model']}: {result['scans']} scans, {result['points']} points scored")
    for name, iou in result["iou"].items():
        print(f"  {name:<18}{iou:7.2f} %")
    print(f"  {'mIoU':<18}{result['miou']:7.2f} %   accuracy {result['accuracy']:.2f} %")
    for key, ms in result["inference_ms"].items():
        print(f"  inference {key}: {ms} ms (this machine)")


def _export(args) -> int:
    from models.export import ExportError, export
    from models.train import CheckpointError

    metrics = None
    if args.metrics:
        try:
            doc = json.loads(args.metrics.read_text())
            metrics = {"test_miou": doc["miou"], **{f"test_iou_{k}": v for k, v in doc["iou"].items()}}
        except (OSError, ValueError, KeyError) as exc:
            return _fail(f"{args.metrics}: not an evaluate --json result ({type(exc).__name__})", "export")
    try:
        widths = None if args.widths == "fixed" else tuple(int(w) for w in args.widths.split(",") if w)
    except ValueError:
        return _fail(f"--widths {args.widths!r}: expected comma-separated integers or 'fixed'", "export")
    try:
        onnx, card, diff = export(args.checkpoint, args.out, args.height, args.width, metrics, widths=widths)
    except (CheckpointError, ExportError) as exc:
        return _fail(str(exc), "export")
    print(f"wrote {onnx} and {card}; max |ORT - PyTorch| = {diff:.2e}")
    return 0


def _models(args) -> int:
    from models.network import format_table, parameter_table

    print(format_table(parameter_table(args.classes)))
    return 0
