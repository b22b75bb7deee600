"""Any Ouster width through one model: a dynamic-width export, and the rewrite of an older fixed graph.

The shipped model has no checkpoint; its graph was freed by models/dynamic_width.py. These tests check
the rewrite on a network whose PyTorch outputs are known at every width.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from forksense.contracts.modelcard import ModelCard, card_path
from models import network
from models.dynamic_width import make_width_dynamic
from models.export import export_onnx, max_difference
from models.network import SegmentationNet

# the old-style exports below trace float(h * w) on purpose: torch's warning about it is the point
OLD_TRACE = pytest.mark.filterwarnings("ignore:Converting a tensor to a Python float")
SHIPPED = Path(__file__).resolve().parents[2] / "models" / "shipped" / "forksense_edge.onnx"


def _net() -> SegmentationNet:
    torch.manual_seed(0)
    net = SegmentationNet("shufflenet_xs", 10, "normalised").eval()
    for m in net.modules():  # non-trivial attention scores, so a wrong scale shows in the logits
        if isinstance(m, network.Attention):
            torch.nn.init.normal_(m.score.weight, std=1.0)
    return net


def _old_forward(self, x):  # the attention as older exports traced it: float(h * w) is a constant
    b, _, h, w = x.shape
    value = self.value(x)
    scores = self.score(torch.tanh(self.query(x) + self.key(x)))
    weights = torch.softmax(scores.reshape(b, 1, h * w), dim=-1).reshape(b, 1, h, w)
    return value * (weights * float(h * w))


def test_dynamic_export_matches_pytorch_at_every_width(tmp_path):
    net = _net()
    path = tmp_path / "m.onnx"
    export_onnx(net, path, 16, 64)
    assert max_difference(net, path, 16, (32, 64, 128)) < 1e-4


@OLD_TRACE
def test_rewrite_frees_a_fixed_width_graph(tmp_path, monkeypatch):
    net = _net()
    fixed, freed = tmp_path / "fixed.onnx", tmp_path / "freed.onnx"
    with monkeypatch.context() as m:
        m.setattr(network.Attention, "forward", _old_forward)
        export_onnx(net, fixed, 16, 64, dynamic_width=False)
    assert make_width_dynamic(fixed, freed) == 4  # one scale per attention level
    x = np.random.default_rng(0).standard_normal((2, 8, 16, 64)).astype(np.float32)
    a = ort.InferenceSession(str(fixed), providers=["CPUExecutionProvider"]).run(None, {"input": x})[0]
    b = ort.InferenceSession(str(freed), providers=["CPUExecutionProvider"]).run(None, {"input": x})[0]
    np.testing.assert_array_equal(a, b)  # bit-identical at the traced width
    assert max_difference(net, freed, 16, (32, 64, 128)) < 1e-4  # and right at the others


@OLD_TRACE
def test_rewrite_is_needed_for_an_old_graph(tmp_path, monkeypatch):
    """Without the rewrite a graph whose width is merely relabelled scales by the trace's H*W."""
    import onnx

    net = _net()
    fixed = tmp_path / "fixed.onnx"
    with monkeypatch.context() as m:
        m.setattr(network.Attention, "forward", _old_forward)
        export_onnx(net, fixed, 16, 64)  # dynamic axes, but the scale constant is baked
    model = onnx.load(str(fixed))
    assert any(n.op_type == "Mul" for n in model.graph.node)
    with pytest.raises(AssertionError):
        assert max_difference(net, fixed, 16, (32,)) < 1e-4


def test_shipped_model_takes_every_128_row_mode():
    if not SHIPPED.is_file():
        pytest.skip("no shipped model")
    card = ModelCard.load(card_path(SHIPPED))
    assert card.input.accepted_widths == (512, 1024, 2048) and card.input.width == 2048
    session = ort.InferenceSession(str(SHIPPED), providers=["CPUExecutionProvider"])
    assert session.get_inputs()[0].shape == ["batch", 8, 128, "width"]
    rng = np.random.default_rng(0)
    for w in card.input.accepted_widths:
        x = rng.standard_normal((1, 8, 128, w)).astype(np.float32)
        (out,) = session.run(None, {"input": x})
        assert out.shape == (1, 10, 128, w) and np.isfinite(out).all()
