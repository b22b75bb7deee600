"""Fixtures: a tiny exported ONNX segmentation net with a matching model card (no shipped model needed)."""

from __future__ import annotations

from pathlib import Path

import pytest

from forksense.contracts.modelcard import InputSpec

H, W = 16, 64


def export_tiny_model(
    path: Path, spec: InputSpec, classes: int = 10, seed: int = 0, fixed_width: bool = False
) -> Path:
    """A small conv net with a softmax attention (input "input" B x 8 x H x W, output "logits" B x K x H x W,
    dynamic batch)."""
    import torch
    from torch import nn

    from models.export import export_with_card

    class Attention(nn.Module):
        """The paper's kind of attention: one softmax over all H*W positions scaling the features."""

        def __init__(self, c: int) -> None:
            super().__init__()
            self.score = nn.Conv2d(c, 1, 1)

        def forward(self, x):
            w = torch.softmax(self.score(x).flatten(2), dim=-1).view_as(x[:, :1])
            return x * w * (x.shape[2] * x.shape[3])

    torch.manual_seed(seed)
    net = nn.Sequential(
        nn.Conv2d(len(spec.channels), 16, 3, padding=1),
        nn.BatchNorm2d(16),
        nn.ReLU(),
        Attention(16),
        nn.Conv2d(16, 16, 3, padding=1),
        nn.ReLU(),
        nn.Conv2d(16, classes, 1),
    ).eval()
    # a card that takes several widths gets a dynamic width axis (fixed_width: a wrong graph for it)
    return export_with_card(net, path, spec, "tiny-conv", dynamic_width=not fixed_width)


@pytest.fixture(scope="session")
def tiny_spec() -> InputSpec:
    return InputSpec(height=H, width=W)


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory, tiny_spec) -> Path:
    return export_tiny_model(tmp_path_factory.mktemp("model") / "tiny.onnx", tiny_spec)


@pytest.fixture(scope="session")
def tiny_exporter():
    """`export_tiny_model(path, spec)` for tests that need a tiny model of another input size."""
    return export_tiny_model
