"""The shipped default model: its card matches the file, the class table and the input contract."""

from __future__ import annotations

from pathlib import Path

import onnxruntime as ort
import pytest

from forksense.contracts.classes import CLASSES
from forksense.contracts.modelcard import DEFAULT_CHANNELS, ModelCard, card_path, file_sha256

SHIPPED = Path(__file__).resolve().parents[2] / "models" / "shipped"


def _model() -> Path:
    found = sorted(p for p in SHIPPED.glob("*.onnx") if not p.stem.endswith("_int8"))
    if not found:
        pytest.skip("no shipped model in models/shipped")
    assert len(found) == 1, "the inference service expects exactly one fp32 shipped model"
    return found[0]


def test_card_matches_file_and_class_table():
    model = _model()
    card = ModelCard.load(card_path(model))
    assert card.onnx_sha256 == file_sha256(model)
    assert [(c.id, c.name) for c in card.classes] == [(c.id, c.name) for c in CLASSES]
    assert card.input.channels == DEFAULT_CHANNELS and card.opset == 17
    assert card.input.std != (1.0,) * 8  # mean/std computed from the training data
    assert model.stat().st_size < 20 * 2**20


def test_onnx_io_contract():
    model = _model()
    card = ModelCard.load(card_path(model))
    session = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    (inp,), (out,) = session.get_inputs(), session.get_outputs()
    assert (inp.name, out.name) == ("input", "logits")
    # one accepted width: fixed in the graph; several (every Ouster mode): a dynamic width axis
    width = card.input.width if len(card.input.accepted_widths) == 1 else "width"
    assert inp.shape[1:] == [8, card.input.height, width] and isinstance(inp.shape[0], str)
    assert out.shape[1:] == [len(CLASSES), card.input.height, width]
    assert inp.type == "tensor(float)"
