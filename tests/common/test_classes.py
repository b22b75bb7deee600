"""forksense.contracts.classes: the one class table (docs/design.md, Classes)."""

from forksense.contracts import classes
from forksense.contracts.classes import CLASSES, SafetyRole

DESIGN_TABLE = [
    "unlabeled",
    "car",
    "forklift",
    "person",
    "object",
    "driveable_ground",
    "other_ground",
    "lane_marking",
    "vegetation",
    "building",
]


def test_ids_contiguous_from_zero_and_names_as_designed():
    assert [c.id for c in CLASSES] == list(range(len(CLASSES)))
    assert classes.names() == DESIGN_TABLE
    assert classes.NUM_CLASSES == 10 and classes.IGNORE_ID == 0


def test_names_and_colours_unique_and_valid():
    assert len({c.name for c in CLASSES}) == len(CLASSES)
    assert len({c.color for c in CLASSES}) == len(CLASSES)
    for c in CLASSES:
        assert len(c.color) == 3 and all(isinstance(v, int) and 0 <= v <= 255 for v in c.color)


def test_safety_roles():
    assert classes.ids_with_role(SafetyRole.IGNORED) == [0]
    assert classes.ids_with_role(SafetyRole.PERSON) == [classes.class_id("person")]
    assert classes.ids_with_role(SafetyRole.FREE) == [5, 7]
    assert classes.ids_with_role(SafetyRole.NOT_DRIVEABLE) == [6]
    assert classes.ids_with_role(SafetyRole.OBSTACLE) == [1, 2, 4, 8, 9]
    assert sorted(classes.ids_with_role(*SafetyRole)) == list(range(len(CLASSES)))


def test_lookup_by_name():
    for c in CLASSES:
        assert classes.class_id(c.name) == c.id and classes.BY_NAME[c.name] is c
