"""Training configuration: one pydantic model per section, unknown keys rejected, loaded from YAML.

`load_config(path)` turns every problem (missing file, YAML syntax, unknown or invalid key) into one
`ConfigError` line that names the file, before anything is trained. The effective config is saved
beside the checkpoints (`OUT/config.yaml`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, model_validator

from forksense.config import ConfigError as ConfigError  # re-exported: the models area raises it
from forksense.config import load
from forksense.contracts.classes import BY_NAME, NUM_CLASSES
from models.network import ATTENTION_MODES, BACKBONES, resolve_backbone


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RandomiseSection(Strict):
    """Domain randomisation (models/randomise.py); every field as in its RandomiseConfig."""

    probability: float = Field(0.8, ge=0, le=1)
    gain_min: float = Field(0.25, gt=0)
    gain_max: float = Field(1.5, gt=0)
    gamma_min: float = Field(0.7, gt=0)
    gamma_max: float = Field(1.5, gt=0)
    mount_deg: float = Field(2.0, ge=0)
    mount_height_m: float = Field(0.1, ge=0)
    range_noise_m: float = Field(0.03, ge=0)
    pixel_dropout: float = Field(0.1, ge=0, lt=1)
    beam_dropout: float = Field(0.02, ge=0, lt=1)


class DataConfig(Strict):
    root: Path  # SemanticKITTI-layout folder (dataset.yaml with a split)
    train_split: str = "train"
    valid_split: str = "valid"
    cache_dir: Path | None = None  # None: ROOT/.forksense_cache
    normals: Literal["forward", "scharr"] = "forward"
    crop_width: int | None = Field(512, gt=0)  # azimuth crop for training; None = full scans
    roll: bool = True
    flip_probability: float = Field(0.5, ge=0, le=1)
    focus_classes: list[str] = []  # class names that crops are centred on now and then (rare classes)
    focus_probability: float = Field(0.0, ge=0, le=1)
    stats_frames: int = Field(64, gt=0)  # frames used for the input mean/std
    valid_max_frames: int | None = Field(None, gt=0)  # cap on validation frames per epoch
    randomise: RandomiseSection | None = None  # domain randomisation of training items; None: off
    # Sampling weight of a training frame that holds person pixels (1: uniform); drawn with replacement
    person_frame_weight: float = Field(1.0, ge=1)


class LossConfig(Strict):
    ce_weight: float = Field(1.0, ge=0)
    tversky_weight: float = Field(1.0, ge=0)
    alpha: float = Field(0.3, ge=0)  # weight of false positives
    beta: float = Field(0.7, ge=0)  # weight of false negatives (0.7 favours recall: persons)
    # Per class id for the cross-entropy, or "auto": (frequency in the training labels) ** -0.5,
    # normalised to mean 1 over the labelled classes and clipped to [0.1, 10].
    class_weights: list[float] | Literal["auto"] | None = None


class OptimConfig(Strict):
    lr: float = Field(1e-3, gt=0)
    batch_size: int = Field(8, gt=0)
    epochs: int = Field(30, gt=0)
    max_steps_per_epoch: int | None = Field(None, gt=0)
    plateau_patience: int = Field(3, ge=0)
    plateau_factor: float = Field(0.5, gt=0, lt=1)
    weight_decay: float = Field(0.0, ge=0)
    # bf16 autocast of the forward pass (CPU AMX / CUDA); loss and optimizer stay fp32. Measured on the
    # 2-core CPU before use: see models/README.md (it can be slower, e.g. for depthwise convs).
    autocast: Literal["none", "bf16"] = "none"
    max_minutes: float | None = Field(None, gt=0)  # stop after the epoch that passes this wall time


class InitConfig(Strict):
    checkpoint: Path | None = None  # pretrain-then-fine-tune: start from this checkpoint
    backbone_weights: Path | None = None  # a torchvision state dict file (no downloads here)


class TrainConfig(Strict):
    name: str = "model"
    backbone: str = "shufflenet_xs"
    attention: str = "normalised"
    num_classes: int = Field(NUM_CLASSES, gt=1)
    height: int = Field(128, gt=0)
    width: int = Field(2048, gt=0)
    out_dir: Path = Path("runs/model")
    device: Literal["auto", "cpu", "cuda"] = "auto"
    threads: int = Field(2, gt=0)
    seed: int = 0
    data: DataConfig
    loss: LossConfig = LossConfig()
    optim: OptimConfig = OptimConfig()
    init: InitConfig = InitConfig()

    @model_validator(mode="after")
    def _check(self) -> TrainConfig:
        self.backbone = resolve_backbone(self.backbone)
        if self.attention not in ATTENTION_MODES:
            raise ValueError(f"attention must be one of {ATTENTION_MODES}")
        unknown = [n for n in self.data.focus_classes if n not in BY_NAME]
        if unknown:
            raise ValueError(f"data.focus_classes: unknown class names {unknown}")
        if isinstance(self.loss.class_weights, list) and len(self.loss.class_weights) != self.num_classes:
            raise ValueError(f"loss.class_weights needs {self.num_classes} entries")
        stride = BACKBONES[self.backbone].deep_stride
        crop = self.data.crop_width or self.width
        if self.height % stride or crop % stride or self.width % stride:
            raise ValueError(
                f"height, width and crop_width must be multiples of {stride} for {self.backbone}"
            )
        return self


def load_config(path: str | Path) -> TrainConfig:
    """The validated config; paths in it are taken relative to the working directory."""
    return load(TrainConfig, path, what="training config")


def save_config(cfg: TrainConfig, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False))
