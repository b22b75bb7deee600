"""Export a checkpoint to ONNX (opset 17) with its model card beside it.

`forksense export CKPT --out FILE.onnx`: input "input" (B, 8, H, W) float32, output "logits"
(B, K, H, W), batch dynamic (the inference service runs 1 or 2: one per sensor), H and W fixed to the
checkpoint's InputSpec unless given. The card (`FILE.card.json`, forksense/contracts/modelcard.py) records
the backbone, the InputSpec with the training data's mean/std, the class table, the ONNX file's sha256,
the training data and the metrics. Export checks itself: ONNX Runtime's output must equal PyTorch's
within `atol` on a random input at batch 1 and 2, or the export fails.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch

from forksense.contracts.classes import NUM_CLASSES
from forksense.contracts.modelcard import InputSpec, ModelCard, card_path, file_sha256
from models.train import model_from_checkpoint

OPSET = 17
INPUT_NAME, OUTPUT_NAME = "input", "logits"


class ExportError(RuntimeError):
    pass


def export_onnx(model: torch.nn.Module, path: Path, height: int, width: int, channels: int = 8) -> None:
    """The one ONNX export of the project (CLI, benchmarks, test fixtures): opset 17, input "input"
    (B, channels, H, W), output "logits", batch dynamic."""
    model = model.eval().cpu()
    dummy = torch.zeros(2, channels, height, width)
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():  # the TorchScript exporter warns that it is legacy
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            model,
            (dummy,),
            str(path),
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            opset_version=OPSET,
            dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
            dynamo=False,  # the TorchScript exporter: stable output names and dynamic batch at opset 17
        )


def export_with_card(model: torch.nn.Module, path: Path, spec: InputSpec, backbone: str) -> Path:
    """`export_onnx` at the spec's size, and a model card beside it (the file's sha256, the spec)."""
    export_onnx(model, path, spec.height, spec.width, len(spec.channels))
    card = ModelCard(
        name=path.stem, backbone=backbone, onnx_sha256=file_sha256(path), input=spec, opset=OPSET
    )
    card.save(card_path(path))
    return path


def max_difference(model: torch.nn.Module, path: Path, height: int, width: int, seed: int = 0) -> float:
    """Largest |ORT - PyTorch| over batch 1 and 2 on random inputs."""
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(seed)
    worst = 0.0
    for batch in (1, 2):
        x = rng.standard_normal((batch, 8, height, width)).astype(np.float32)
        with torch.no_grad():
            ref = model(torch.from_numpy(x)).numpy()
        (out,) = session.run([OUTPUT_NAME], {INPUT_NAME: x})
        if out.shape != ref.shape:
            raise ExportError(f"{path}: ONNX output shape {out.shape} differs from PyTorch's {ref.shape}")
        worst = max(worst, float(np.abs(out - ref).max()))
    return worst


def card_for(ckpt: dict, onnx_path: Path, spec: InputSpec, metrics: dict[str, float] | None) -> ModelCard:
    history = ckpt.get("history") or []
    best = max(history, key=lambda r: r["val_miou"]) if history else None
    notes = f"SegmentationNet (models/network.py), attention '{ckpt['attention']}'; " + (
        f"best validation mIoU {100 * best['val_miou']:.2f}% at epoch {best['epoch']}"
        if best
        else "untrained"
    )
    return ModelCard(
        name=onnx_path.stem,
        backbone=ckpt["backbone"],
        onnx_sha256=file_sha256(onnx_path),
        opset=OPSET,
        input=spec,
        input_name=INPUT_NAME,
        output_name=OUTPUT_NAME,
        training_data=str(ckpt.get("training_data", "")),
        metrics=metrics or ({"val_miou": round(100 * best["val_miou"], 3)} if best else {}),
        notes=notes,
    )


def export(
    ckpt_path: str | Path,
    out: str | Path,
    height: int | None = None,
    width: int | None = None,
    metrics: dict[str, float] | None = None,
    atol: float = 1e-4,
) -> tuple[Path, Path, float]:
    """Write FILE.onnx and FILE.card.json; returns (onnx, card, max |ORT - PyTorch|)."""
    out = Path(out)
    model, ckpt = model_from_checkpoint(ckpt_path)
    if ckpt["num_classes"] != NUM_CLASSES:
        raise ExportError(
            f"{ckpt_path}: {ckpt['num_classes']} classes, the class table has {NUM_CLASSES}: fine-tune first"
        )
    spec = InputSpec.model_validate(ckpt["input_spec"])
    spec = spec.model_copy(update={"height": height or spec.height, "width": width or spec.width})
    export_onnx(model, out, spec.height, spec.width)
    diff = max_difference(model, out, spec.height, spec.width)
    if diff > atol:
        raise ExportError(f"{out}: ONNX Runtime differs from PyTorch by {diff:.2e} (> {atol:.0e})")
    card = card_for(ckpt, out, spec, metrics)
    card.save(card_path(out))
    return out, card_path(out), diff
