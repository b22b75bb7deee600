"""The paper's segmentation network, built the way the authors' public code builds it.

`SemanticNetworkWithFPN` in the authors' `src/models/semanticFCN.py` (their public SemanticLiDAR code):

- input (B, 8, H, W): range, reflectivity, then the "meta" channels x, y, z, nx, ny, nz (the order of
  `forksense.contracts.modelcard.DEFAULT_CHANNELS`; the last six are the re-injected ones);
- a torchvision backbone whose first conv becomes a stride-1 3x3 conv taking 8 channels;
- before every strided stage the meta channels, nearest-downsampled to that stage's input resolution,
  overwrite the last 6 channels of the previous stage's output (3D-MiniNet style, keeps weight shapes);
- neck per level: 3x3 conv + BN + ReLU, then the additive attention module (q, k, v 1x1 convs,
  score = 1x1(tanh(q + k)), softmax over all H*W positions);
- FPN: each coarser level upsampled by a transposed conv to H/2 x W/2, concatenated with the stride-2 level;
- head: two 3x3 conv + BN + ReLU, then a transposed conv (k4, s2, p1) to H x W x K.

Deliberate differences from the authors' code, each for a stated reason:
- the head outputs plain logits (the authors add ELU + 1, which only shifts the logits into ]0, inf[;
  it has no parameters, so parameter counts are unchanged);
- the ResNet stem keeps torchvision's bn1 (the authors' stem skips it although it stays in the model;
  all-parameter counts are unchanged, the used count grows by 128);
- the attention output scale is selectable (`attention=`): "paper" is the authors' `v * w`, whose scale
  is about 1/(H*W) (below fp16's normal range at 128 x 2048, and different between training crops and
  full scans); "normalised" is `v * w * (H*W)` (mean weight 1); "residual" is `v * w + v`.

The whole torchvision model stays inside (`self.backbone`) so that "all parameters counted", as in the
paper's table, matches the authors' class; `used_parameter_count` counts only what the forward pass runs.
Run `python -m models.network --table` for the table against the paper.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

META_CHANNELS = 6  # x, y, z, nx, ny, nz: the last six input channels
INPUT_CHANNELS = 8
ATTENTION_MODES = ("paper", "normalised", "residual", "lite")


@dataclass(frozen=True)
class BackboneSpec:
    """One backbone: torchvision constructor, family and the authors' neck widths.

    `widths` is the authors' `base_channels`: [deepest stage output, then the neck widths of levels
    4, 3, 2, 1]. `deep_stride` is the stride of the deepest level (16 for ResNet, else 8).
    """

    torchvision_name: str
    family: str
    widths: tuple[int, int, int, int, int]
    deep_stride: int
    paper_row: str
    paper_params_m: float | None
    # Our CPU variants only: neck output widths of levels 1..4 (None: the authors' widths) and whether
    # the deepest level is stage 3's output itself (as the authors do for EfficientNet) instead of conv5.
    neck_widths: tuple[int, int, int, int] | None = None
    skip_conv5: bool = False
    # Edge variants only: the first conv's stride (rows, columns) and depthwise-separable neck/head convs.
    # An OS0-128 column spans 0.18 deg of azimuth and a row 0.7 deg of elevation: a column stride of 4
    # makes the pixels about square and cuts every later layer's work by 4.
    stem_stride: tuple[int, int] = (1, 1)
    separable: bool = False

    def stage_channels(self) -> tuple[int, int, int, int]:
        """Output channels of the four backbone levels (H/2, H/4, H/8, deepest)."""
        deep, w4, w3, w2, _ = self.widths
        return (w2, w3, w4, deep)

    def neck_channels(self) -> tuple[int, int, int, int]:
        _, w4, w3, w2, w1 = self.widths
        return self.neck_widths or (w1, w2, w3, w4)


BACKBONES: dict[str, BackboneSpec] = {
    "resnet18": BackboneSpec("resnet18", "resnet", (512, 256, 128, 64, 32), 16, "ResNet18", 9.03),
    "resnet34": BackboneSpec("resnet34", "resnet", (512, 256, 128, 64, 32), 16, "ResNet34", 24.27),
    "resnet50": BackboneSpec("resnet50", "resnet", (2048, 1024, 512, 256, 128), 16, "ResNet50", 65.15),
    "shufflenet_s": BackboneSpec(
        "shufflenet_v2_x0_5", "shufflenet", (1024, 192, 96, 48, 24), 8, "ShuffleNet (s)", 3.73
    ),
    "shufflenet_m": BackboneSpec(
        "shufflenet_v2_x1_0", "shufflenet", (1024, 464, 232, 116, 24), 8, "ShuffleNet (m)", 7.98
    ),
    "shufflenet_l": BackboneSpec(
        "shufflenet_v2_x1_5", "shufflenet", (1024, 704, 352, 176, 24), 8, "ShuffleNet (l)", 17.41
    ),
    "efficientnet_s": BackboneSpec(
        "efficientnet_v2_s", "efficientnet", (128, 128, 64, 48, 168), 8, "EfficientNet (s)", 22.69
    ),
    "efficientnet_m": BackboneSpec(
        "efficientnet_v2_m", "efficientnet", (160, 160, 80, 48, 168), 8, "EfficientNet (m)", 55.60
    ),
    "efficientnet_l": BackboneSpec(
        "efficientnet_v2_l", "efficientnet", (192, 192, 96, 64, 168), 8, "EfficientNet (l)", 120.31
    ),
    # Not a paper row: ShuffleNetV2 x0.5 with the 1024-wide conv5 left out and a narrower neck, so that
    # the dual inference fits a 2-core CPU (see models/README.md for the timing that chose it).
    "shufflenet_xs": BackboneSpec(
        "shufflenet_v2_x0_5",
        "shufflenet",
        (192, 192, 96, 48, 24),
        8,
        "(ours, CPU)",
        None,
        neck_widths=(16, 24, 32, 48),
        skip_conv5=True,
    ),
    # Not a paper row: the same backbone for the 2-core edge CPU (models/README.md, "shufflenet_edge"):
    # first conv strided 1 x 4, depthwise-separable neck and head, the "lite" attention.
    "shufflenet_edge": BackboneSpec(
        "shufflenet_v2_x0_5",
        "shufflenet",
        (192, 192, 96, 48, 24),
        8,
        "(ours, edge CPU)",
        None,
        neck_widths=(24, 32, 48, 64),
        skip_conv5=True,
        stem_stride=(1, 4),
        separable=True,
    ),
}
# The authors' class's counts, 20-class head, all parameters counted.
AUTHORS_PARAMS_M = {
    "resnet18": 14.17,
    "resnet34": 24.28,
    "resnet50": 65.16,
    "shufflenet_s": 3.73,
    "shufflenet_m": 9.82,
    "shufflenet_l": 17.42,
    "efficientnet_s": 22.70,
    "efficientnet_m": 55.61,
    "efficientnet_l": 120.32,
    "shufflenet_xs": None,
    "shufflenet_edge": None,
}
ALIASES = {spec.torchvision_name: name for name, spec in BACKBONES.items() if spec.paper_params_m is not None}


def resolve_backbone(name: str) -> str:
    """Our backbone key for either our name or the torchvision name; a clear error otherwise."""
    if name in BACKBONES:
        return name
    if name in ALIASES:
        return ALIASES[name]
    known = sorted(BACKBONES) + sorted(ALIASES)
    raise ValueError(f"unknown backbone {name!r}; known: {', '.join(known)}")


class Attention(nn.Module):
    """Additive single-map attention: softmax over H*W of 1x1(tanh(q + k)) weighting v.

    "lite" computes q + k with one 1x1 conv: (Wq x + bq) + (Wk x + bk) = (Wq + Wk) x + (bq + bk), so
    it is the same function class as "normalised" with one conv less at every level.
    """

    def __init__(self, channels: int, mode: str = "paper"):
        super().__init__()
        if mode not in ATTENTION_MODES:
            raise ValueError(f"attention must be one of {ATTENTION_MODES}, not {mode!r}")
        self.mode = mode
        self.query = nn.Conv2d(channels, channels, 1)
        if mode != "lite":
            self.key = nn.Conv2d(channels, channels, 1)
        self.value = nn.Conv2d(channels, channels, 1)
        self.score = nn.Conv2d(channels, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        value = self.value(x)
        qk = self.query(x) if self.mode == "lite" else self.query(x) + self.key(x)
        scores = self.score(torch.tanh(qk))
        # flatten/view_as instead of reshape(b, 1, h * w): the ONNX graph keeps a dynamic width.
        weights = torch.softmax(scores.flatten(2), dim=-1).view_as(scores)
        if self.mode in ("normalised", "lite"):
            # Mean weight 1 (weights / their mean = weights * H*W, without H*W as a constant in the
            # graph): the same output scale at every resolution and inside fp16's range.
            return value * (weights / weights.mean(dim=(2, 3), keepdim=True))
        if self.mode == "residual":
            return value * weights + value
        return value * weights


def _conv_bn_relu(cin: int, cout: int, separable: bool = False) -> nn.Sequential:
    if separable:  # depthwise 3x3 then pointwise 1x1: about 9 / cout + 1 / 9 of a full 3x3 conv's work
        return nn.Sequential(
            nn.Conv2d(cin, cin, 3, padding=1, groups=cin, bias=False),
            nn.Conv2d(cin, cout, 1),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
        )
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def _stride1_conv(old: nn.Conv2d, stride: tuple[int, int] = (1, 1)) -> nn.Conv2d:
    """The backbone's first conv as a 3x3 conv taking our 8 channels (same output width), stride 1
    (the paper) or the edge variants' stem stride."""
    return nn.Conv2d(INPUT_CHANNELS, old.out_channels, 3, stride=stride, padding=1, bias=old.bias is not None)


def _build_torchvision(spec: BackboneSpec, weights_path: str | Path | None) -> nn.Module:
    import torchvision.models as tvm

    model = getattr(tvm, spec.torchvision_name)(weights=None)
    if weights_path is not None:
        path = Path(weights_path)
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
            model.load_state_dict(state)
        except (OSError, RuntimeError, KeyError, ValueError) as exc:
            raise ValueError(f"{path}: not a {spec.torchvision_name} state dict ({exc})") from None
    return model


def _split_backbone(spec: BackboneSpec, tv: nn.Module) -> tuple[nn.Module, list[nn.Module]]:
    """Replace the first conv and return (stem, [stage1..stage4]) as the authors split them."""
    if spec.family == "resnet":
        tv.conv1 = _stride1_conv(tv.conv1)
        stem = nn.Sequential(tv.conv1, tv.bn1, tv.relu, tv.maxpool)
        return stem, [tv.layer1, tv.layer2, tv.layer3, tv.layer4]
    if spec.family == "shufflenet":
        # No maxpool: the stem runs at H, stage2 at H/2, stage3 H/4, stage4 and conv5 at H/8.
        tv.conv1[0] = _stride1_conv(tv.conv1[0], spec.stem_stride)
        deepest = nn.Identity() if spec.skip_conv5 else tv.conv5
        return tv.conv1, [tv.stage2, tv.stage3, tv.stage4, deepest]
    # EfficientNetV2: stem features[0], then features[2], [3], [4]; the deepest level is features[4]'s
    # output itself (with meta re-injected), so features[1] and [5:] are kept but never run.
    tv.features[0][0] = _stride1_conv(tv.features[0][0])
    return tv.features[0], [tv.features[2], tv.features[3], tv.features[4], nn.Identity()]


def _inject(features: torch.Tensor, meta: torch.Tensor) -> torch.Tensor:
    """Overwrite the last META_CHANNELS channels with the meta image at this resolution."""
    return torch.cat([features[:, :-META_CHANNELS], meta], dim=1)


def _downsample(meta: torch.Tensor, factor: int, stem: tuple[int, int] = (1, 1)) -> torch.Tensor:
    # Nearest with an integer factor is plain striding (what F.interpolate(mode="nearest") picks).
    return meta[:, :, :: factor * stem[0], :: factor * stem[1]]


class SegmentationNet(nn.Module):
    """(B, 8, H, W) float32 -> (B, K, H, W) logits. H divisible by 16 (ResNet) or 8, W likewise."""

    def __init__(
        self,
        backbone: str = "shufflenet_s",
        num_classes: int = 10,
        attention: str = "normalised",
        weights_path: str | Path | None = None,
    ):
        super().__init__()
        self.backbone_name = resolve_backbone(backbone)
        spec = BACKBONES[self.backbone_name]
        self.spec = spec
        self.num_classes = num_classes
        self.attention_mode = attention
        self.backbone = _build_torchvision(spec, weights_path)
        stem, stages = _split_backbone(spec, self.backbone)
        self.stem = stem
        self.stages = nn.ModuleList(stages)
        necks = spec.neck_channels()
        sep = spec.separable
        self.necks = nn.ModuleList(
            [_conv_bn_relu(cin, cout, sep) for cin, cout in zip(spec.stage_channels(), necks, strict=True)]
        )
        self.attentions = nn.ModuleList([Attention(c, attention) for c in necks])
        # Each coarser level to H/2 x W/2 with c // factor channels; level 1 (stride 2) is used as it is.
        factors = (2, 4, spec.deep_stride // 2)
        self.upsamples = nn.ModuleList(
            [nn.ConvTranspose2d(c, c // f, f, stride=f) for c, f in zip(necks[1:], factors, strict=True)]
        )
        w1 = necks[0]
        fused = w1 + sum(c // f for c, f in zip(necks[1:], factors, strict=True))
        # Back to H x W from the stride-2 level (times the stem stride): kernel 2s, stride s, padding s/2.
        up = (2 * spec.stem_stride[0], 2 * spec.stem_stride[1])
        self.head = nn.Sequential(
            _conv_bn_relu(fused, w1, sep),
            _conv_bn_relu(w1, w1, sep),
            nn.ConvTranspose2d(
                w1, num_classes, (2 * up[0], 2 * up[1]), stride=up, padding=(up[0] // 2, up[1] // 2)
            ),
        )

    def encode(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The four backbone levels (H/2, H/4, H/8, deepest) with meta re-injection between stages."""
        meta = x[:, -META_CHANNELS:]
        s = self.spec.stem_stride
        x1 = self.stages[0](self.stem(x))
        x2 = self.stages[1](_inject(x1, _downsample(meta, 2, s)))
        x3 = self.stages[2](_inject(x2, _downsample(meta, 4, s)))
        x4 = self.stages[3](_inject(x3, _downsample(meta, 8, s)))
        return [x1, x2, x3, x4]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        levels = self.encode(x)
        levels = [att(neck(f)) for f, neck, att in zip(levels, self.necks, self.attentions, strict=True)]
        fused = [levels[0]] + [up(f) for f, up in zip(levels[1:], self.upsamples, strict=True)]
        return self.head(torch.cat(fused, dim=1))


def parameter_count(model: nn.Module) -> int:
    """All parameters, as the paper's table counts them."""
    return sum(p.numel() for p in model.parameters())


def used_parameter_count(model: nn.Module, height: int = 16, width: int = 64) -> int:
    """Parameters of the modules that a forward pass actually runs (found with forward hooks)."""
    ran: set[int] = set()
    hooks = [
        m.register_forward_hook(lambda mod, _i, _o: ran.add(id(mod)))
        for m in model.modules()
        if not list(m.children())
    ]
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            model(torch.zeros(1, INPUT_CHANNELS, height, width))
    finally:
        for h in hooks:
            h.remove()
        model.train(was_training)
    params = {id(p): p for m in model.modules() if id(m) in ran for p in m.parameters(recurse=False)}
    return sum(p.numel() for p in params.values())


def parameter_table(num_classes: int = 20) -> list[dict[str, object]]:
    """One row per backbone: paper figure, authors' class figure, ours (all) and ours (used)."""
    rows = []
    for name, spec in BACKBONES.items():
        model = SegmentationNet(name, num_classes=num_classes)
        rows.append(
            {
                "backbone": name,
                "paper_row": spec.paper_row,
                "paper_m": spec.paper_params_m,
                "authors_m": AUTHORS_PARAMS_M[name],
                "all_m": parameter_count(model) / 1e6,
                "used_m": used_parameter_count(model) / 1e6,
            }
        )
    return rows


def format_table(rows: list[dict[str, object]]) -> str:
    lines = [
        f"{'backbone':<16}{'paper row':<18}{'paper':>8}{'authors':>9}{'ours all':>10}{'ours used':>11}",
    ]
    for r in rows:
        paper = f"{r['paper_m']:>7.2f}M" if r["paper_m"] is not None else f"{'-':>8}"
        authors = f"{r['authors_m']:>8.2f}M" if r["authors_m"] is not None else f"{'-':>9}"
        lines.append(
            f"{r['backbone']:<16}{r['paper_row']:<18}{paper}{authors}{r['all_m']:>9.2f}M{r['used_m']:>10.2f}M"
        )
    lines.append("20-class head; 'all' counts every parameter (as the paper), 'used' only those run.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--table", action="store_true", help="print the parameter table against the paper")
    parser.add_argument("--classes", type=int, default=20, help="head size for the table (paper: 20)")
    args = parser.parse_args(argv)
    if not args.table:
        parser.print_help()
        return 2
    print(format_table(parameter_table(args.classes)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
