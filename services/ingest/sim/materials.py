"""Named materials and sensor-model constants of the yard simulator, read from calibration.yaml.

The constants are data (calibration.yaml, each with the real recording and statistic it came from);
this module only loads them and draws a material of a kind from a seeded generator:

    m = material("car_paint", rng)          # albedo drawn in the kind's range
    m = material("vest_tape", rng)          # retroreflective: reflectivity drawn in 101..255
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from services.ingest.sim.prims import Material

CALIBRATION_FILE = Path(__file__).with_name("calibration.yaml")


@functools.lru_cache(maxsize=1)
def calibration() -> dict[str, Any]:
    """The parsed calibration file (cached: it is read once per process)."""
    data = yaml.safe_load(CALIBRATION_FILE.read_text())
    for key in ("reflectivity", "detection", "range_noise", "mixed_pixels", "specks", "materials", "retro"):
        if key not in data:
            raise ValueError(f"{CALIBRATION_FILE}: missing section {key!r}")
    return data


def albedo_range(kind: str) -> tuple[float, float]:
    lo, hi = calibration()["materials"][kind]
    return float(lo), float(hi)


def material(kind: str, rng: np.random.Generator, leafy: bool = False) -> Material:
    """A material of a named kind: albedo (or retroreflective value) drawn uniformly in its range."""
    retro = calibration()["retro"]
    if kind in retro:
        lo, hi = retro[kind]
        return Material(0.5, int(rng.integers(int(lo), int(hi) + 1)))
    lo, hi = albedo_range(kind)
    return Material(float(rng.uniform(lo, hi)), leafy=leafy or kind == "leaves")


def mid(kind: str, leafy: bool = False) -> Material:
    """The middle of a kind's range (for fixed parts such as the ego truck's body)."""
    lo, hi = albedo_range(kind)
    return Material((lo + hi) / 2, leafy=leafy)
