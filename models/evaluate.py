"""Point-wise evaluation of a model on a SemanticKITTI-layout dataset (`forksense evaluate`).

Each scan goes through the service's preprocessing (`preprocess_points`, then `pack` with the model
card's InputSpec), the model predicts a label image (never the ignored class), and the prediction is
taken back to every point of the file through the frame's `pixel_index` (an unordered cloud projected
spherically has several points per pixel; every one of them is scored). The confusion matrix and the
scores follow the official SemanticKITTI evaluator (models/metrics.py).

Models: an `.onnx` file (with its `.card.json` beside it) runs through ONNX Runtime, so evaluation needs
no torch; a `.pt` checkpoint runs through torch. Default: the one model in models/shipped/.
Scans go through the model in pairs (batch 2, as the inference service runs both sensors); the median
time per model call is reported for batch 2 (and batch 1 for an odd last scan).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from forksense.contracts.classes import IGNORE_ID, NUM_CLASSES
from forksense.contracts.modelcard import CardError, InputSpec, card_path, read_card
from forksense.lidar.preprocessing import normals_settings, pack, preprocess_points
from forksense.paths import SHIPPED_MODELS_DIR as SHIPPED_DIR
from models.data import open_kitti
from models.metrics import confusion, report


class ModelLoadError(ValueError):
    """A model that cannot be evaluated; one line naming the file."""


def shipped_model(shipped_dir: Path = SHIPPED_DIR) -> Path:
    found = sorted(p for p in shipped_dir.glob("*.onnx") if not p.stem.endswith("_int8"))
    if len(found) != 1:
        raise ModelLoadError(f"{shipped_dir}: expected one shipped .onnx model, found {len(found)}")
    return found[0]


class OnnxModel:
    """An ONNX model and its card; __call__ maps (B, C, H, W) float32 to (B, K, H, W) logits."""

    def __init__(self, path: Path, threads: int = 2):
        import onnxruntime as ort

        try:
            self.card = read_card(card_path(path))
        except CardError as exc:
            raise ModelLoadError(str(exc)) from None
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # ORT raises its own Fail/InvalidGraph/NoSuchFile types
            raise ModelLoadError(f"{path}: ONNX Runtime cannot load it ({type(exc).__name__})") from None
        self.spec = self.card.input
        self.name = path.name

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.session.run([self.card.output_name], {self.card.input_name: x})[0]


class TorchModel:
    """A training checkpoint; the InputSpec comes from the checkpoint."""

    def __init__(self, path: Path, threads: int = 2):
        import torch

        from models.train import CheckpointError, model_from_checkpoint

        torch.set_num_threads(threads)
        try:
            self.model, ckpt = model_from_checkpoint(path)
        except CheckpointError as exc:
            raise ModelLoadError(str(exc)) from None
        self.spec = InputSpec.model_validate(ckpt["input_spec"])
        self.name = path.name
        self._torch = torch

    def __call__(self, x: np.ndarray) -> np.ndarray:
        with self._torch.no_grad():
            return self.model(self._torch.from_numpy(x)).numpy()


def load_model(path: str | Path | None, threads: int = 2):
    path = Path(path) if path is not None else shipped_model()
    if not path.exists():
        raise ModelLoadError(f"{path}: model file not found")
    if path.suffix == ".onnx":
        return OnnxModel(path, threads)
    if path.suffix in (".pt", ".pth"):
        return TorchModel(path, threads)
    raise ModelLoadError(f"{path}: expected an .onnx model or a .pt checkpoint")


def predict(logits: np.ndarray) -> np.ndarray:
    """(B, K, H, W) logits to (B, H, W) uint8 labels, never the ignored class."""
    masked = logits.copy()
    masked[:, IGNORE_ID] = -np.inf
    return masked.argmax(axis=1).astype(np.uint8)


@dataclass
class Evaluation:
    conf: np.ndarray
    scans: int = 0
    times_ms: dict[int, list[float]] = field(default_factory=lambda: {1: [], 2: []})

    def result(self, model_name: str) -> dict:
        out = report(self.conf)
        out["scans"] = self.scans
        out["model"] = model_name
        out["inference_ms"] = {
            f"batch{b}_median": round(float(np.median(t)), 1) for b, t in self.times_ms.items() if t
        }
        return out


def _input(frame, spec: InputSpec) -> np.ndarray:
    p = preprocess_points(frame.xyz_m, frame.reflectivity, frame.extrinsics, **normals_settings(spec))
    return pack(p, spec)


def _score_pair(model, frames, spec: InputSpec, ev: Evaluation) -> None:
    x = np.stack([_input(f, spec) for f in frames])
    t0 = time.perf_counter()
    logits = model(x)
    ev.times_ms[len(frames)].append(1000 * (time.perf_counter() - t0))
    for frame, labels in zip(frames, predict(logits), strict=True):
        point_pred = labels.reshape(-1)[frame.pixel_index]  # back to every point of the file
        ev.conf += confusion(point_pred, frame.point_labels, NUM_CLASSES)
        ev.scans += 1


def evaluate(
    model, data: str | Path, split: str | None = "test", max_scans: int | None = None, progress: bool = True
) -> Evaluation:
    """Score the model on every scan of a split (or the first max_scans)."""
    ds = open_kitti(data, split)
    spec = model.spec
    ev = Evaluation(np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64))
    n = len(ds) if max_scans is None else min(max_scans, len(ds))
    pending = []
    from tqdm import tqdm

    for i in tqdm(range(n), desc="evaluate", unit="scan", file=sys.stderr, disable=not progress):
        frame = ds.read(i)
        problem = spec.shape_mismatch(*frame.reflectivity.shape)
        if problem is not None:
            raise ModelLoadError(f"{ds.frames[i].bin_path}: {problem}")
        pending.append(frame)
        if len(pending) == 2:
            _score_pair(model, pending, spec, ev)
            pending = []
    if pending:
        _score_pair(model, pending, spec, ev)
    return ev


def seed_summary(results: list[dict]) -> dict:
    """Mean and worst mIoU and per-class IoU over several test sets (one per seed), in percent."""
    names = list(results[0]["iou"])
    mious = [r["miou"] for r in results]
    return {
        "datasets": len(results),
        "miou_mean": round(float(np.mean(mious)), 3),
        "miou_worst": round(float(np.min(mious)), 3),
        "iou_mean": {n: round(float(np.mean([r["iou"][n] for r in results])), 3) for n in names},
        "iou_worst": {n: round(float(np.min([r["iou"][n] for r in results])), 3) for n in names},
    }


def card_metrics(doc: dict) -> dict[str, float]:
    """The model card's metrics from an `evaluate --json` result: one test set (test_miou, test_iou_C),
    several (test_miou_mean / _worst, test_iou_C_mean / _worst) and, with --real, the worst real-data
    check over every recording and sensor (real_near_ground_min, real_above_non_ground_min,
    real_person_max). KeyError / TypeError where the document is none of these."""
    out: dict[str, float] = {}
    if "summary" in doc:
        s = doc["summary"]
        out = {"test_miou_mean": s["miou_mean"], "test_miou_worst": s["miou_worst"]}
        for name in s["iou_mean"]:
            out[f"test_iou_{name}_mean"] = s["iou_mean"][name]
            out[f"test_iou_{name}_worst"] = s["iou_worst"][name]
    elif "miou" in doc:
        out = {"test_miou": doc["miou"], **{f"test_iou_{k}": v for k, v in doc["iou"].items()}}
    checked = [s for r in doc.get("real", []) for s in r.get("sensors", {}).values()]
    for key, name, pick in (
        ("near_ground_ground", "real_near_ground_min", min),
        ("above_non_ground", "real_above_non_ground_min", min),
        ("person", "real_person_max", max),
    ):
        values = [s[key] for s in checked if s.get(key) is not None]
        if values:
            out[name] = pick(values)
    if not out:
        raise KeyError("miou")
    return out


def write_plots(ev: Evaluation, out_dir: Path, title: str) -> list[Path]:
    """confusion.png (row-normalised over ground truth, ignored class left out) and iou.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from forksense.contracts.classes import CLASSES

    out_dir.mkdir(parents=True, exist_ok=True)
    real = [c for c in CLASSES if c.id != IGNORE_ID]
    ids = [c.id for c in real]
    conf = ev.conf[np.ix_(ids, ids)].T.astype(np.float64)  # rows: ground truth
    norm = conf / np.maximum(conf.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(len(real)), [c.name for c in real], rotation=60, ha="right")
    ax.set_yticks(range(len(real)), [c.name for c in real])
    for i in range(len(real)):
        for j in range(len(real)):
            if norm[i, j] >= 0.005:
                ax.text(j, i, f"{100 * norm[i, j]:.0f}", ha="center", va="center", fontsize=7)
    ax.set_xlabel("predicted")
    ax.set_ylabel("ground truth")
    ax.set_title(f"{title}: confusion (% of ground truth)")
    fig.tight_layout()
    paths = [out_dir / "confusion.png", out_dir / "iou.png"]
    fig.savefig(paths[0], dpi=90)
    plt.close(fig)
    res = report(ev.conf)
    fig, ax = plt.subplots(figsize=(7, 4))
    names = list(res["iou"])
    ax.bar(names, [res["iou"][n] for n in names], color=[np.array(c.color) / 255 for c in real])
    ax.axhline(res["miou"], color="k", linestyle="--", label=f"mIoU {res['miou']:.1f}%")
    ax.set_ylabel("IoU %")
    ax.set_ylim(0, 100)
    ax.set_title(f"{title}: per-class IoU")
    ax.tick_params(axis="x", rotation=60)
    ax.legend()
    fig.tight_layout()
    fig.savefig(paths[1], dpi=90)
    plt.close(fig)
    return paths
