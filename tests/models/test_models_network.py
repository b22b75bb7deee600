"""The network: forward shapes for every backbone, parameter counts of the authors' class, attention."""

from __future__ import annotations

import pytest
import torch

from models.network import (
    AUTHORS_PARAMS_M,
    BACKBONES,
    Attention,
    SegmentationNet,
    parameter_count,
    resolve_backbone,
    used_parameter_count,
)

# The seven rows that the authors' class reproduces (the authors' SemanticNetworkWithFPN), 20-class head.
REPRODUCED = (
    "resnet34",
    "resnet50",
    "shufflenet_s",
    "shufflenet_l",
    "efficientnet_s",
    "efficientnet_m",
    "efficientnet_l",
)


@pytest.mark.parametrize("name", sorted(BACKBONES))
def test_forward_shape_tiny_input(name):
    torch.manual_seed(0)
    model = SegmentationNet(name, num_classes=10).eval()
    with torch.no_grad():
        out = model(torch.randn(2, 8, 16, 64))
    assert out.shape == (2, 10, 16, 64)
    assert torch.isfinite(out).all()


@pytest.mark.parametrize("name", REPRODUCED)
def test_parameter_count_matches_authors_class(name):
    count = parameter_count(SegmentationNet(name, num_classes=20)) / 1e6
    assert count == pytest.approx(AUTHORS_PARAMS_M[name], rel=1e-3)


@pytest.mark.parametrize("name", ["resnet18", "shufflenet_m"])
def test_rows_the_paper_misreports_match_authors_class_not_paper(name):
    count = parameter_count(SegmentationNet(name, num_classes=20)) / 1e6
    assert count == pytest.approx(AUTHORS_PARAMS_M[name], rel=1e-3)
    assert count != pytest.approx(BACKBONES[name].paper_params_m, rel=0.05)


def test_efficientnet_uses_a_small_part_of_its_parameters():
    model = SegmentationNet("efficientnet_s", num_classes=20)
    used = used_parameter_count(model) / 1e6
    assert 2.5 < used < 3.6  # the authors' class: about 3.0 M used of 22.7 M counted
    assert parameter_count(model) / 1e6 > 20


def test_first_conv_is_stride1_3x3_on_8_channels():
    for name in ("resnet18", "shufflenet_s", "efficientnet_s"):
        first = next(m for m in SegmentationNet(name).modules() if isinstance(m, torch.nn.Conv2d))
        assert (first.in_channels, first.kernel_size, first.stride) == (8, (3, 3), (1, 1))


def test_meta_channels_are_reinjected_at_every_stage():
    """Changing only x..nz (channels 2..7) must change what enters stage 2, 3 and 4 beyond stage 1's path."""
    model = SegmentationNet("shufflenet_s").eval()
    seen = []
    for stage in model.stages[1:]:
        stage.register_forward_hook(lambda m, i, o: seen.append(i[0][:, -6:].clone()))
    x = torch.randn(1, 8, 16, 64)
    with torch.no_grad():
        model(x)
    for k, meta_in in zip((2, 4, 8), seen, strict=True):
        assert torch.equal(meta_in, x[:, 2:, ::k, ::k])


def test_unknown_backbone_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown backbone 'resnet101'"):
        resolve_backbone("resnet101")
    assert resolve_backbone("shufflenet_v2_x0_5") == "shufflenet_s"


def test_attention_modes_output_scale():
    """'paper' scales by about 1/(H*W); 'normalised' keeps the value's scale at any resolution."""
    torch.manual_seed(0)
    att = Attention(8, "paper").eval()
    norm = Attention(8, "normalised").eval()
    norm.load_state_dict(att.state_dict())
    for h, w in ((16, 64), (32, 256)):
        x = torch.randn(1, 8, h, w)
        with torch.no_grad():
            value = att.value(x).abs().mean()
            paper, normalised = att(x).abs().mean(), norm(x).abs().mean()
        assert paper < value / (h * w) * 10
        assert normalised == pytest.approx(float(paper) * h * w, rel=1e-4)
        assert 0.1 < normalised / value < 10


def test_lite_attention_is_normalised_with_query_and_key_summed():
    """q(x) + k(x) is one 1x1 conv with summed weights: 'lite' computes exactly 'normalised'."""
    torch.manual_seed(0)
    norm = Attention(8, "normalised").eval()
    lite = Attention(8, "lite").eval()
    assert not hasattr(lite, "key")
    with torch.no_grad():
        lite.query.weight.copy_(norm.query.weight + norm.key.weight)
        lite.query.bias.copy_(norm.query.bias + norm.key.bias)
        for name in ("value", "score"):
            getattr(lite, name).load_state_dict(getattr(norm, name).state_dict())
        x = torch.randn(2, 8, 16, 64)
        torch.testing.assert_close(lite(x), norm(x), rtol=1e-5, atol=1e-5)


def test_edge_variant_strides_columns_and_reinjects_meta_at_its_resolutions():
    model = SegmentationNet("shufflenet_edge").eval()
    first = next(m for m in model.modules() if isinstance(m, torch.nn.Conv2d))
    assert first.stride == (1, 4)
    seen = []
    for stage in model.stages[1:]:
        stage.register_forward_hook(lambda m, i, o: seen.append(i[0][:, -6:].clone()))
    x = torch.randn(1, 8, 32, 256)
    with torch.no_grad():
        out = model(x)
    assert out.shape == (1, 10, 32, 256)
    for k, meta_in in zip((2, 4, 8), seen, strict=True):
        assert torch.equal(meta_in, x[:, 2:, ::k, :: 4 * k])
    # fewer parameters used than the xs variant, and depthwise convs in neck and head
    assert used_parameter_count(model) < used_parameter_count(SegmentationNet("shufflenet_xs"))
    assert any(isinstance(m, torch.nn.Conv2d) and m.groups > 1 for m in model.head.modules())
