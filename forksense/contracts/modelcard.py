"""The model card: what a model expects as input and what it predicts.

It travels beside the ONNX file (`<model>.card.json`). Preprocessing packs Frames by its `input`
section; the inference service refuses a model whose card does not match the preprocessing config.
Pure module: no Zenoh, no protobuf.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, model_validator

from forksense.contracts.classes import CLASSES

CHANNEL_NAMES = ("x", "y", "z", "range", "reflectivity", "nx", "ny", "nz")
# The paper's 8 channels: range and reflectivity, then "meta" x, y, z, nx, ny, nz. The last six are the
# ones the network re-injects at every change of resolution, so they come last.
DEFAULT_CHANNELS = ("range", "reflectivity", "x", "y", "z", "nx", "ny", "nz")


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class InputSpec(Strict):
    """How the C x H x W input is packed: channel order and per-channel (value - mean) / std.

    `reflectivity` enters as the sensor's calibrated uint8 value divided by `reflectivity_scale`
    before mean/std (the authors divide by 255).
    """

    channels: tuple[str, ...] = DEFAULT_CHANNELS
    mean: tuple[float, ...] = (0.0,) * 8
    std: tuple[float, ...] = (1.0,) * 8
    height: int = Field(128, gt=0)
    width: int = Field(2048, gt=0)  # the width the model was trained (and is benchmarked) at
    # Every image width the model accepts (a fully convolutional network exported with a dynamic width
    # axis takes each Ouster mode: 512, 1024, 2048 columns). Empty: `width` only.
    widths: tuple[int, ...] = ()
    reflectivity_scale: float = Field(255.0, gt=0)
    normals: str = Field("forward", pattern="^(forward|scharr)$")
    normals_max_jump_m: float = Field(0.5, gt=0)  # neighbours further apart in range: no normal
    normals_rel_jump: float = Field(0.1, ge=0)  # ... plus this fraction of the range

    @model_validator(mode="after")
    def _check(self) -> InputSpec:
        unknown = [c for c in self.channels if c not in CHANNEL_NAMES]
        if unknown:
            raise ValueError(f"unknown input channels {unknown}; known: {list(CHANNEL_NAMES)}")
        if not (len(self.channels) == len(self.mean) == len(self.std)):
            raise ValueError("channels, mean and std must have the same length")
        if any(s <= 0 for s in self.std):
            raise ValueError("std must be positive")
        if self.widths and self.width not in self.widths:
            raise ValueError(f"widths {list(self.widths)} must include width {self.width}")
        return self

    @property
    def accepted_widths(self) -> tuple[int, ...]:
        return tuple(sorted(self.widths)) if self.widths else (self.width,)

    def accepts(self, rows: int, columns: int) -> bool:
        return rows == self.height and columns in self.accepted_widths

    def describe_shape(self) -> str:
        """'128 x 512/1024/2048' : the image sizes this spec takes, for one-line errors."""
        return f"{self.height} x {'/'.join(str(w) for w in self.accepted_widths)}"

    def shape_mismatch(self, rows: int, columns: int, what: str = "scan") -> str | None:
        """None when a rows x columns image fits; else one line naming both."""
        if self.accepts(rows, columns):
            return None
        return f"{what} is {rows} x {columns}, the model takes {self.describe_shape()}"

    def sha256(self) -> str:
        return hashlib.sha256(self.model_dump_json().encode()).hexdigest()


class ClassEntry(Strict):
    id: int
    name: str


class ModelCard(Strict):
    name: str
    backbone: str
    onnx_sha256: str = ""
    opset: int = 17
    input: InputSpec = InputSpec()
    classes: tuple[ClassEntry, ...] = tuple(ClassEntry(id=c.id, name=c.name) for c in CLASSES)
    input_name: str = "input"
    output_name: str = "logits"
    training_data: str = ""
    metrics: dict[str, float] = {}
    notes: str = ""

    @classmethod
    def load(cls, path: str | Path) -> ModelCard:
        return cls.model_validate_json(Path(path).read_text())

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.model_dump(mode="json"), indent=2) + "\n")

    def mismatches(self, spec: InputSpec) -> list[str]:
        """Differences between this card's input and a preprocessing config's, as readable lines."""
        out = []
        for field in InputSpec.model_fields:
            mine, theirs = getattr(self.input, field), getattr(spec, field)
            if mine != theirs:
                out.append(f"{field}: model card has {mine!r}, preprocessing has {theirs!r}")
        ours = tuple(ClassEntry(id=c.id, name=c.name) for c in CLASSES)
        if self.classes != ours:
            out.append("classes: model card's class table differs from forksense/contracts/classes.py")
        return out


class CardError(ValueError):
    """A model card that is missing or does not read as a ModelCard: one line naming the file and why."""


def read_card(path: str | Path) -> ModelCard:
    """The model card at `path` (the card file itself, see `card_path`), or CardError with one line."""
    try:
        return ModelCard.load(path)
    except FileNotFoundError:
        raise CardError(f"{Path(path).parent}: model card {Path(path).name} not found") from None
    except (OSError, ValueError) as exc:
        raise CardError(f"{path}: model card cannot be read: {str(exc).splitlines()[0]}") from None


def card_path(onnx_path: str | Path) -> Path:
    p = Path(onnx_path)
    return p.with_name(p.stem + ".card.json")


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
