"""forksense.contracts.modelcard: the card that travels with an ONNX file."""

import hashlib

import pytest
from pydantic import ValidationError

from forksense.contracts.classes import CLASSES
from forksense.contracts.modelcard import (
    CHANNEL_NAMES,
    DEFAULT_CHANNELS,
    ClassEntry,
    InputSpec,
    ModelCard,
    card_path,
    file_sha256,
)


def test_defaults_are_the_papers_eight_channels():
    spec = InputSpec()
    assert spec.channels == DEFAULT_CHANNELS and sorted(spec.channels) == sorted(CHANNEL_NAMES)
    assert (spec.height, spec.width) == (128, 2048)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"channels": ("range", "rgb"), "mean": (0, 0), "std": (1, 1)}, "unknown input channels"),
        ({"channels": ("range",), "mean": (0.0, 0.0), "std": (1.0,)}, "same length"),
        ({"channels": ("range",), "mean": (0.0,), "std": (0.0,)}, "std must be positive"),
        ({"height": 0}, "height"),
        ({"normals": "sobel"}, "normals"),
        ({"reflectivity_scale": 0}, "reflectivity_scale"),
        ({"unknown_key": 1}, "unknown_key"),
    ],
)
def test_invalid_input_spec(kwargs, match):
    with pytest.raises(ValidationError, match=match):
        InputSpec(**kwargs)


def test_spec_is_frozen():
    with pytest.raises(ValidationError):
        InputSpec().height = 64


def test_sha256_is_stable_and_sensitive():
    a, b = InputSpec(), InputSpec()
    assert a.sha256() == b.sha256() and len(a.sha256()) == 64
    assert InputSpec(width=1024).sha256() != a.sha256()
    assert InputSpec(mean=(0.0,) * 7 + (0.5,)).sha256() != a.sha256()
    expected = hashlib.sha256(a.model_dump_json().encode()).hexdigest()
    assert a.sha256() == expected


def test_matching_card_has_no_mismatches():
    assert ModelCard(name="m", backbone="resnet18").mismatches(InputSpec()) == []


def test_mismatches_name_each_field():
    card = ModelCard(name="m", backbone="resnet18", input=InputSpec(width=1024, normals="scharr"))
    lines = card.mismatches(InputSpec())
    assert len(lines) == 2
    assert lines[0].startswith("width: model card has 1024, preprocessing has 2048")
    assert lines[1].startswith("normals:")


def test_mismatched_class_table():
    classes = tuple(ClassEntry(id=c.id, name=c.name) for c in CLASSES[:-1])
    lines = ModelCard(name="m", backbone="b", classes=classes).mismatches(InputSpec())
    assert lines == ["classes: model card's class table differs from forksense/contracts/classes.py"]


def test_save_load_round_trip(tmp_path):
    card = ModelCard(name="m", backbone="b", input=InputSpec(height=64), metrics={"miou": 51.5})
    path = tmp_path / "m.card.json"
    card.save(path)
    assert ModelCard.load(path) == card


def test_load_rejects_unknown_keys(tmp_path):
    path = tmp_path / "m.card.json"
    path.write_text('{"name": "m", "backbone": "b", "colour": 1}')
    with pytest.raises(ValidationError, match="colour"):
        ModelCard.load(path)


def test_card_path_and_file_sha256(tmp_path):
    assert card_path("models/x/net.onnx").as_posix() == "models/x/net.card.json"
    p = tmp_path / "blob.bin"
    data = bytes(range(256)) * 9000  # spans several read blocks
    p.write_bytes(data)
    assert file_sha256(p) == hashlib.sha256(data).hexdigest() == file_sha256(p)


def test_read_card_names_the_file_and_the_reason_in_one_line(tmp_path):
    from forksense.contracts.modelcard import CardError, read_card

    missing = tmp_path / "none.card.json"
    with pytest.raises(CardError, match=r": model card none\.card\.json not found$"):
        read_card(missing)
    bad = tmp_path / "bad.card.json"
    bad.write_text('{"name": "m", "backbone": "b", "colour": 1}')
    with pytest.raises(CardError) as err:
        read_card(bad)
    assert str(err.value).startswith(f"{bad}: model card cannot be read: ") and "\n" not in str(err.value)
    good = tmp_path / "good.card.json"
    ModelCard(name="m", backbone="b").save(good)
    assert read_card(good).name == "m"
