"""The class table (docs/design.md, Classes): one list of records, never parallel lists.

Everything that needs class names, colours or safety roles (training, evaluation, the recorder's
AnnotationContext, the safety policy, model cards) reads this table.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class SafetyRole(enum.Enum):
    IGNORED = "ignored"  # unlabeled / no return: ignored in training and evaluation
    OBSTACLE = "obstacle"
    PERSON = "person"
    FREE = "free"  # driveable
    NOT_DRIVEABLE = "not_driveable"  # an obstacle when raised inside the path


@dataclass(frozen=True)
class SemanticClass:
    id: int
    name: str
    color: tuple[int, int, int]  # RGB
    safety: SafetyRole


CLASSES: tuple[SemanticClass, ...] = (
    SemanticClass(0, "unlabeled", (0, 0, 0), SafetyRole.IGNORED),
    SemanticClass(1, "car", (100, 150, 245), SafetyRole.OBSTACLE),
    SemanticClass(2, "forklift", (255, 165, 0), SafetyRole.OBSTACLE),
    SemanticClass(3, "person", (255, 30, 30), SafetyRole.PERSON),
    SemanticClass(4, "object", (200, 40, 255), SafetyRole.OBSTACLE),
    SemanticClass(5, "driveable_ground", (128, 128, 128), SafetyRole.FREE),
    SemanticClass(6, "other_ground", (75, 0, 75), SafetyRole.NOT_DRIVEABLE),
    SemanticClass(7, "lane_marking", (255, 255, 90), SafetyRole.FREE),
    SemanticClass(8, "vegetation", (0, 175, 0), SafetyRole.OBSTACLE),
    SemanticClass(9, "building", (0, 200, 255), SafetyRole.OBSTACLE),
)

NUM_CLASSES = len(CLASSES)
IGNORE_ID = 0
BY_NAME: dict[str, SemanticClass] = {c.name: c for c in CLASSES}


def class_id(name: str) -> int:
    return BY_NAME[name].id


def names() -> list[str]:
    return [c.name for c in CLASSES]


def ids_with_role(*roles: SafetyRole) -> list[int]:
    return [c.id for c in CLASSES if c.safety in roles]
