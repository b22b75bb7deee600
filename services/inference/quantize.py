"""Static INT8 quantisation of a segmentation model (ONNX Runtime, QDQ, per-channel weights).

Calibrated on real model inputs: frames of a SemanticKITTI-layout dataset (for instance from
`forksense sim generate`) or `.npz` files from `forksense preprocess`, both run through the shared
preprocessing (`forksense.lidar.preprocessing`) and packed by the fp32 model's card, so the
calibration sees exactly what the service will feed. Frames after the calibration ones are held out:
fp32 and INT8 are both run on them and compared (argmax agreement over valid pixels, and accuracy
against the labels where the data has labels). The INT8 model gets its own card beside it, with those
figures under `metrics`. Not imported by the service; the CLI (`forksense quantize`) calls `quantize`.
"""

from __future__ import annotations

import logging
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forksense.contracts.classes import IGNORE_ID
from forksense.contracts.modelcard import CardError, InputSpec, card_path, file_sha256, read_card
from services.inference.postprocess import classify

log = logging.getLogger("forksense.inference.quantize")

METHODS = ("minmax", "percentile", "entropy")
# Only the convolutions: they carry nearly all the compute. The attention's softmax over all H*W
# positions gives weights of ~1/(H*W) (models/README.md, attention) that an 8-bit activation range
# flattens to zero; quantising every op type took a model from 85 % to 8 % accuracy (measured).
QUANTIZED_OPS = ("Conv", "ConvTranspose")


class QuantizeError(RuntimeError):
    """A bad model, card or calibration set; the message is one line naming the file."""


@dataclass(frozen=True)
class Sample:
    input: np.ndarray  # float32 C x H x W, packed per the card
    valid: np.ndarray  # bool H x W
    labels: np.ndarray | None  # uint8 H x W forksense ids, or None


def _evenly(n: int, count: int) -> list[int]:
    """`count` indices spread over range(n), so that calibration sees every sequence, not the first one."""
    return sorted({int(i) for i in np.linspace(0, n - 1, num=min(count, n))}) if n else []


def load_samples(data: Path, spec: InputSpec, count: int) -> list[Sample]:
    """Up to `count` model inputs, evenly spread over a SemanticKITTI-layout folder or `.npz` files."""
    from forksense.lidar.preprocessing import Preprocessed, PreprocessError, pack, preprocess_points

    try:
        if (data / "sequences").is_dir():
            from forksense.lidar.kitti import KittiDataset, KittiFormatError

            try:
                ds = KittiDataset(data, require_labels=False)
            except KittiFormatError as exc:
                raise QuantizeError(str(exc)) from None
            out = []
            for i in _evenly(len(ds), count):
                f = ds.read(i)
                p = preprocess_points(f.xyz_m, f.reflectivity, f.extrinsics, normals=spec.normals)
                out.append(Sample(pack(p, spec), p.valid.astype(bool), f.labels))
            return out
        files = sorted(data.glob("**/*.npz"))
        if not files:
            raise QuantizeError(f"{data}: neither a SemanticKITTI-layout folder nor a folder of .npz files")
        out = []
        for i in _evenly(len(files), count):
            with np.load(files[i]) as z:
                p = Preprocessed.from_npz_dict(z)
                labels = np.asarray(z["labels"], np.uint8) if "labels" in z else None
            out.append(Sample(pack(p, spec), p.valid.astype(bool), labels))
        return out
    except PreprocessError as exc:
        raise QuantizeError(f"{data}: {exc}") from None


def split_samples(data: Path, spec: InputSpec, calib_frames: int, holdout_frames: int, heldout: Path | None):
    """(calibration, held out): held-out frames from `heldout` if given, else every k-th frame of `data`."""
    if heldout is not None:
        calib, held = load_samples(data, spec, calib_frames), load_samples(heldout, spec, holdout_frames)
        if not calib or not held:
            raise QuantizeError(f"{data if not calib else heldout}: no frames")
        return calib, held
    samples = load_samples(data, spec, calib_frames + holdout_frames)
    if len(samples) < 2:
        raise QuantizeError(f"{data}: {len(samples)} frame(s); need at least 2 (calibration + held out)")
    n_held = max(1, min(holdout_frames, len(samples) - calib_frames, len(samples) - 1))
    held_idx = set(_evenly(len(samples), n_held))
    calib = [x for i, x in enumerate(samples) if i not in held_idx]
    return calib, [samples[i] for i in sorted(held_idx)]


def _reader(input_name: str, samples: list[Sample]):
    from onnxruntime.quantization import CalibrationDataReader

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self._it = iter(samples)

        def get_next(self):
            s = next(self._it, None)
            return None if s is None else {input_name: s.input[None]}

    return Reader()


def _run_all(model: Path, name: str, samples: list[Sample]) -> list[np.ndarray]:
    import onnxruntime as ort

    sess = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    return [classify(sess.run(None, {name: s.input[None]})[0][0])[0] for s in samples]


def compare(fp32: Path, int8: Path, input_name: str, samples: list[Sample]) -> dict[str, float]:
    """Held-out agreement of the two models, in percent, over valid pixels (and labelled pixels)."""
    a, b = _run_all(fp32, input_name, samples), _run_all(int8, input_name, samples)
    agree = total = hit_a = hit_b = labelled = 0
    for s, la, lb in zip(samples, a, b, strict=True):
        agree += int(np.count_nonzero((la == lb) & s.valid))
        total += int(np.count_nonzero(s.valid))
        if s.labels is not None:
            m = s.valid & (s.labels != IGNORE_ID)
            hit_a += int(np.count_nonzero((la == s.labels) & m))
            hit_b += int(np.count_nonzero((lb == s.labels) & m))
            labelled += int(np.count_nonzero(m))
    out = {"int8_argmax_agreement_pct": 100.0 * agree / max(total, 1), "heldout_frames": float(len(samples))}
    if labelled:
        out |= {"fp32_accuracy_pct": 100.0 * hit_a / labelled, "int8_accuracy_pct": 100.0 * hit_b / labelled}
    return out


def _producers(model: Path, output: str) -> list[str]:
    """The node that writes the logits: it stays float, so that 8-bit logits cannot tie the argmax."""
    import onnx

    return [n.name for n in onnx.load(str(model)).graph.node if output in n.output and n.name]


def quantize(
    model: Path,
    data: Path,
    out: Path,
    calib_frames: int = 16,
    holdout_frames: int = 8,
    method: str = "minmax",
    heldout: Path | None = None,
) -> dict[str, float]:
    """Write `out` (INT8 QDQ) and its card; returns the held-out comparison with the fp32 model."""
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    if not model.is_file():
        raise QuantizeError(f"{model}: model file not found")
    try:
        card = read_card(card_path(model))
    except CardError as exc:
        raise QuantizeError(str(exc)) from None
    calib, held = split_samples(data, card.input, calib_frames, holdout_frames, heldout)
    log.info("calibrating on %d frames, %d held out, method %s", len(calib), len(held), method)
    methods = {
        "minmax": CalibrationMethod.MinMax,
        "percentile": CalibrationMethod.Percentile,
        "entropy": CalibrationMethod.Entropy,
    }
    with tempfile.TemporaryDirectory() as tmp:
        prepared = Path(tmp) / "prepared.onnx"
        try:
            quant_pre_process(str(model), str(prepared), skip_symbolic_shape=True)
        except Exception as exc:  # shape inference or optimisation failures come as assorted types
            raise QuantizeError(
                f"{model}: cannot prepare for quantisation: {str(exc).splitlines()[0]}"
            ) from None
        quantize_static(
            prepared,
            out,
            _reader(card.input_name, calib),
            quant_format=QuantFormat.QDQ,
            op_types_to_quantize=list(QUANTIZED_OPS),
            nodes_to_exclude=_producers(prepared, card.output_name),
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            calibrate_method=methods[method],
        )  # no CalibMaxIntermediateOutputs: in ORT 1.32 MinMax drops (not folds) the data it clears
    metrics = compare(model, out, card.input_name, held)
    note = f"static INT8 QDQ, per-channel weights, {method} calibration on {len(calib)} frames of {data}"
    note += f", compared on {len(held)} held-out frames of {heldout or data}"
    card.model_copy(
        update={
            "name": card.name + "_int8",
            "onnx_sha256": file_sha256(out),
            "metrics": card.metrics | metrics,
            "notes": (card.notes + "; " if card.notes else "") + note,
        }
    ).save(card_path(out))
    return metrics
