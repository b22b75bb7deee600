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
    p.add_argument(
        "--new-validation",
        action="store_true",
        help="with --resume on other data (a second phase): best.pt is chosen afresh on this validation set",
    )
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar (for log files)")
    p.set_defaults(func=_train)

    p = sub.add_parser("evaluate", help="point-wise mIoU / per-class IoU of a model on a dataset")
    p.add_argument(
        "--model", type=Path, default=None, help=".onnx (with card) or .pt; default: the shipped one"
    )
    p.add_argument(
        "--data",
        type=Path,
        nargs="+",
        default=[],
        help="SemanticKITTI-layout folder(s); several (one per test seed): each scored, then mean and worst",
    )
    p.add_argument(
        "--real",
        type=Path,
        default=None,
        help="label-free checks on every .osf/.pcap recording in this folder (models/realcheck.py)",
    )
    p.add_argument("--real-frames", type=int, default=20, help="frames per sensor for --real")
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
        result = train(
            cfg, resume=args.resume, progress=not args.no_progress, new_validation=args.new_validation
        )
    except (ConfigError, DataError, CheckpointError) as exc:
        return _fail(str(exc), "train")
    print(json.dumps(result))
    return 0


def _evaluate(args) -> int:
    from models.data import DataError
    from models.evaluate import ModelLoadError, evaluate, load_model, seed_summary, write_plots

    if not args.data and args.real is None:
        return _fail("needs --data and/or --real", "evaluate")
    try:
        model = load_model(args.model, args.threads)
        results = []
        for i, data in enumerate(args.data):
            ev = evaluate(model, data, None if args.split == "all" else args.split, args.max_scans)
            result = {"data": str(data), **ev.result(model.name)}
            results.append(result)
            if args.out:
                out = args.out if len(args.data) == 1 else args.out / f"{i}_{data.name}"
                write_plots(ev, out, f"{model.name} on {data.name}")
                (out / "result.json").write_text(json.dumps(result, indent=1) + "\n")
    except (ModelLoadError, DataError) as exc:
        return _fail(str(exc), "evaluate")
    doc = results[0] if len(results) == 1 else {"model": model.name, "per_data": results}
    if len(results) > 1:
        doc["summary"] = seed_summary(results)
    if args.real is not None:
        doc = {**(doc if results else {"model": model.name}), "real": _real(model, args)}
    if args.out and (len(results) != 1 or args.real is not None):
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "result.json").write_text(json.dumps(doc, indent=1) + "\n")
    if args.json:
        print(json.dumps(doc))
        return 0
    for result in results:
        _print_result(result)
    if len(results) > 1:
        _print_summary(doc["summary"])
    if args.real is not None:
        from models.realcheck import format_checks

        print(format_checks(doc["real"]))
    return 0


def _real(model, args) -> list[dict]:
    from models.realcheck import check_all

    return check_all(model, args.real, args.real_frames)


def _print_summary(summary: dict) -> None:
    print(f"over {summary['datasets']} datasets:")
    for key in ("miou", *summary["iou_mean"]):
        mean = summary["miou_mean"] if key == "miou" else summary["iou_mean"][key]
        worst = summary["miou_worst"] if key == "miou" else summary["iou_worst"][key]
        print(f"  {key:<18} mean {mean:7.2f} %   worst {worst:7.2f} %")


def _print_result(result: dict) -> None:
    where = f" on {result['data']}" if "data" in result else ""
    print(f"model {result['model']}{where}: {result['scans']} scans, {result['points']} points scored")
    for name, iou in result["iou"].items():
        print(f"  {name:<18}{iou:7.2f} %")
    print(f"  {'mIoU':<18}{result['miou']:7.2f} %   accuracy {result['accuracy']:.2f} %")
    for key, ms in result["inference_ms"].items():
        print(f"  inference {key}: {ms} ms (this machine)")


def _export(args) -> int:
    from models.evaluate import card_metrics
    from models.export import ExportError, export
    from models.train import CheckpointError

    metrics = None
    if args.metrics:
        try:
            metrics = card_metrics(json.loads(args.metrics.read_text()))
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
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
