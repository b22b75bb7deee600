"""Export a checkpoint to ONNX (opset 17) with its model card beside it.

`forksense export CKPT --out FILE.onnx [--widths 512,1024,2048]`: input "input" (B, 8, H, W) float32,
output "logits" (B, K, H, W); batch and width dynamic (the inference service runs 1 or 2 sensors, each
in any Ouster mode of H rows: the network is fully convolutional and its attention scales by the H*W
it runs at), H fixed to the checkpoint's InputSpec unless given. The card (`FILE.card.json`,
forksense/contracts/modelcard.py) records the backbone, the InputSpec with the training data's
mean/std, the reference width (`input.width`, the training width unless given) and every accepted
width (`input.widths`), the class table, the ONNX file's sha256, the training data and the metrics.
Export checks itself: ONNX Runtime's output must equal PyTorch's within `atol` on a random input at
batch 1 and 2 at every accepted width, or the export fails.

    from models.export import export
    onnx, card, diff = export("runs/x/best.pt", "models/shipped/x.onnx", widths=(512, 1024, 2048))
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


DEFAULT_WIDTHS = (512, 1024, 2048)  # the Ouster modes of a 128-row sensor


def export_onnx(
    model: torch.nn.Module,
    path: Path,
    height: int,
    width: int,
    channels: int = 8,
    dynamic_width: bool = True,
) -> None:
    """The one ONNX export of the project (CLI, benchmarks, test fixtures): opset 17, input "input"
    (B, channels, H, W), output "logits", batch dynamic and, unless `dynamic_width` is off, width too."""
    model = model.eval().cpu()
    dummy = torch.zeros(2, channels, height, width)
    path.parent.mkdir(parents=True, exist_ok=True)
    axes = {0: "batch", 3: "width"} if dynamic_width else {0: "batch"}
    with warnings.catch_warnings():  # the TorchScript exporter warns that it is legacy
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            model,
            (dummy,),
            str(path),
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            opset_version=OPSET,
            dynamic_axes={INPUT_NAME: axes, OUTPUT_NAME: axes},
            dynamo=False,  # the TorchScript exporter: stable output names and dynamic axes at opset 17
        )


def export_with_card(
    model: torch.nn.Module, path: Path, spec: InputSpec, backbone: str, dynamic_width: bool = True
) -> Path:
    """`export_onnx` at the spec's size, and a model card beside it (the file's sha256, the spec). The
    width axis is dynamic where the spec accepts several widths (and `dynamic_width` is on)."""
    dynamic = dynamic_width and len(spec.accepted_widths) > 1
    export_onnx(model, path, spec.height, spec.width, len(spec.channels), dynamic_width=dynamic)
    card = ModelCard(
        name=path.stem, backbone=backbone, onnx_sha256=file_sha256(path), input=spec, opset=OPSET
    )
    card.save(card_path(path))
    return path


def max_difference(
    model: torch.nn.Module, path: Path, height: int, width: int | tuple[int, ...], seed: int = 0
) -> float:
    """Largest |ORT - PyTorch| over batch 1 and 2 on random inputs, at each given width."""
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(seed)
    worst = 0.0
    for w in (width,) if isinstance(width, int) else width:
        for batch in (1, 2):
            x = rng.standard_normal((batch, 8, height, w)).astype(np.float32)
            with torch.no_grad():
                ref = model(torch.from_numpy(x)).numpy()
            (out,) = session.run([OUTPUT_NAME], {INPUT_NAME: x})
            if out.shape != ref.shape:
                raise ExportError(f"{path}: ONNX output shape {out.shape} differs from PyTorch's {ref.shape}")
            worst = max(worst, float(np.abs(out - ref).max()))
    return worst


def check_widths(widths: tuple[int, ...], height: int, stride: int = 8) -> tuple[int, ...]:
    """The widths sorted; ExportError unless each is a positive multiple of the network's stride."""
    bad = [w for w in widths if w <= 0 or w % stride]
    if bad or height % stride:
        raise ExportError(f"height {height} and widths {list(widths)} must be multiples of {stride}")
    return tuple(sorted(set(widths)))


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
    widths: tuple[int, ...] | None = DEFAULT_WIDTHS,
) -> tuple[Path, Path, float]:
    """Write FILE.onnx and FILE.card.json; returns (onnx, card, max |ORT - PyTorch|).

    width: the card's reference width (default the checkpoint's). widths: every width the model is
    exported and checked for (the reference width is always one); None: a fixed-width graph.
    """
    out = Path(out)
    model, ckpt = model_from_checkpoint(ckpt_path)
    if ckpt["num_classes"] != NUM_CLASSES:
        raise ExportError(
            f"{ckpt_path}: {ckpt['num_classes']} classes, the class table has {NUM_CLASSES}: fine-tune first"
        )
    spec = InputSpec.model_validate(ckpt["input_spec"])
    h, w = height or spec.height, width or spec.width
    accepted = check_widths(tuple(widths) + (w,), h, model.spec.deep_stride) if widths else (w,)
    spec = spec.model_copy(update={"height": h, "width": w, "widths": accepted if widths else ()})
    InputSpec.model_validate(spec.model_dump())  # the copy skipped validation
    export_onnx(model, out, h, w, dynamic_width=widths is not None)
    diff = max_difference(model, out, h, accepted)
    if diff > atol:
        raise ExportError(f"{out}: ONNX Runtime differs from PyTorch by {diff:.2e} (> {atol:.0e})")
    card = card_for(ckpt, out, spec, metrics)
    card.save(card_path(out))
    return out, card_path(out), diff
