"""The truck's self mask: its own body as boxes in the vehicle frame (deploy/config/self_mask.yaml).

The simulator renders these boxes as the ego truck's body (labelled forklift, instance EGO_INSTANCE);
a consumer such as the safety stage drops points that fall inside them (grown by margin_m) before it
looks for obstacles, so the truck never stops for its own forks. Pure: numpy, yaml and pydantic.

    mask = load_self_mask()                 # deploy/config/self_mask.yaml
    own = mask.inside(points_vehicle_m)      # (N,) bool
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from forksense.paths import REPO_ROOT

DEFAULT_SELF_MASK_FILE = Path("deploy/config/self_mask.yaml")
EGO_INSTANCE = 0xFFFF  # instance id of the ego truck's own returns in simulated labels


class SelfMaskError(ValueError):
    """A self-mask file that is missing or invalid; the message is one line naming the file."""


class BodyPart(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    box: tuple[float, float, float, float, float, float]  # x0, x1, y0, y1, z0, z1 (vehicle frame, m)
    material: str = "painted_steel"

    @field_validator("box")
    @classmethod
    def _ordered(
        cls, b: tuple[float, float, float, float, float, float]
    ) -> tuple[float, float, float, float, float, float]:
        if not (b[0] < b[1] and b[2] < b[3] and b[4] < b[5]):
            raise ValueError("a box is [x0, x1, y0, y1, z0, z1] with x0 < x1, y0 < y1, z0 < z1")
        return b


class SelfMask(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    margin_m: float = Field(0.05, ge=0.0, le=0.5)
    parts: dict[str, BodyPart] = Field(min_length=1)

    def boxes(self) -> np.ndarray:
        """(P, 6) array of [x0, x1, y0, y1, z0, z1]."""
        return np.array([p.box for p in self.parts.values()], np.float64)

    def inside(self, points: np.ndarray, margin_m: float | None = None) -> np.ndarray:
        """Whether each vehicle-frame point (N, 3) lies in a body box grown by the margin."""
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        m = self.margin_m if margin_m is None else margin_m
        b = self.boxes()
        lo, hi = b[:, 0::2] - m, b[:, 1::2] + m  # (P, 3) each
        out = np.zeros(len(pts), bool)
        for k in range(len(b)):
            out |= np.all((pts >= lo[k]) & (pts <= hi[k]), axis=1)
        return out


def load_self_mask(path: str | Path = DEFAULT_SELF_MASK_FILE) -> SelfMask:
    """Read and validate a self-mask file (relative paths from the repository root)."""
    p = Path(path)
    p = p if p.is_absolute() else REPO_ROOT / p
    try:
        data = yaml.safe_load(p.read_text())
        return SelfMask.model_validate(data)
    except (OSError, yaml.YAMLError) as exc:
        raise SelfMaskError(f"{p}: cannot read self mask: {str(exc).splitlines()[0]}") from None
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(v) for v in first["loc"]) or "(top level)"
        raise SelfMaskError(f"{p}: {where}: {first['msg']}") from None
