"""forksense.config: strict YAML configs with one-line errors naming the file and the key."""

import re

import pytest
from pydantic import Field

from forksense.config import ConfigError, ServiceSettings, StrictModel, load, parse_override, read_yaml


class Inner(StrictModel):
    period_ms: int = Field(100, gt=0)


class Settings(ServiceSettings):
    sensor: str = "front"
    inner: Inner = Inner()


def write(tmp_path, text: str):
    p = tmp_path / "svc.yaml"
    p.write_text(text)
    return p


def one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def test_defaults_without_a_file():
    cfg = load(Settings, None)
    assert (cfg.vehicle, cfg.sensor, cfg.inner.period_ms, cfg.health_period_ms) == ("fk1", "front", 100, 1000)
    assert cfg.zenoh.shm_enabled


def test_file_values(tmp_path):
    cfg = load(Settings, write(tmp_path, "sensor: rear_down\ninner: {period_ms: 5}\n"))
    assert (cfg.sensor, cfg.inner.period_ms) == ("rear_down", 5)


def test_empty_file_gives_defaults(tmp_path):
    assert load(Settings, write(tmp_path, "")).sensor == "front"


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("sensr: x\n", "sensr"),
        ("inner: {period: 5}\n", "inner.period"),
        ("zenoh: {lisen: []}\n", "zenoh.lisen"),
    ],
)
def test_unknown_key_names_file_and_key(tmp_path, text, key):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load(Settings, p)
    msg = one_line(exc)
    assert str(p) in msg and f"{key}: unknown key" in msg


def test_invalid_value_names_file_and_key(tmp_path):
    p = write(tmp_path, "inner: {period_ms: -1}\nvehicle: 'bad id'\n")
    with pytest.raises(ConfigError) as exc:
        load(Settings, p)
    msg = one_line(exc)
    assert str(p) in msg and "inner.period_ms" in msg and "vehicle" in msg


def test_missing_file(tmp_path):
    p = tmp_path / "absent.yaml"
    with pytest.raises(ConfigError) as exc:
        load(Settings, p)
    assert one_line(exc) == f"{p}: no such file"


@pytest.mark.parametrize("text", ["a: [1, 2\n", "a: b: c\n", "\tx: 1\n", "key: 'unterminated\n"])
def test_bad_yaml(tmp_path, text):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        read_yaml(p)
    assert one_line(exc).startswith(f"{p}: cannot read YAML")


def test_a_bad_set_is_blamed_on_set_not_the_file(tmp_path):
    p = write(tmp_path, "")
    with pytest.raises(ConfigError) as exc:
        load(Settings, p, {"vehicle": "fk1", "no_such_key": 3})
    assert one_line(exc).startswith("--set no_such_key=3: no_such_key: unknown key"), one_line(exc)


@pytest.mark.parametrize("text", ["- a\n- b\n", "42\n", "just a string\n"])
def test_top_level_must_be_a_mapping(tmp_path, text):
    with pytest.raises(ConfigError, match="mapping"):
        load(Settings, write(tmp_path, text))


def test_unreadable_path_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError) as exc:
        read_yaml(tmp_path)  # a directory
    assert str(tmp_path) in one_line(exc)


def test_dotted_overrides(tmp_path):
    p = write(tmp_path, "sensor: rear_down\ninner: {period_ms: 5}\n")
    cfg = load(Settings, p, {"inner.period_ms": 7, "zenoh.connect": ["tcp/127.0.0.1:1"], "vehicle": "fk2"})
    assert (cfg.sensor, cfg.inner.period_ms, cfg.vehicle) == ("rear_down", 7, "fk2")
    assert cfg.zenoh.connect == ["tcp/127.0.0.1:1"]


def test_override_of_unknown_key_is_rejected():
    with pytest.raises(ConfigError) as exc:
        load(Settings, None, {"inner.nope": 1})
    assert one_line(exc) == "--set inner.nope=1: inner.nope: unknown key"  # blamed on the override


class Sink(StrictModel):
    mode: str = "connect"
    port: int = 9876


class WithOptional(ServiceSettings):
    grpc: Sink | None = None
    names: list[str] = ["a"]


def test_override_under_a_mapping_that_is_null_in_the_file(tmp_path):
    """`grpc: null` in the file (the shipped recorder.yaml) and --set grpc.mode=serve: a mapping with the
    model's defaults for the rest, not a TypeError from assigning into None."""
    p = write(tmp_path, "grpc: null\n")
    cfg = load(WithOptional, p, {"grpc.mode": "serve"})
    assert cfg.grpc == Sink(mode="serve", port=9876)
    assert load(WithOptional, p).grpc is None


def test_override_of_an_unknown_key_under_a_null_mapping_is_one_line(tmp_path):
    p = write(tmp_path, "grpc: null\n")
    with pytest.raises(ConfigError) as exc:
        load(WithOptional, p, {"grpc.colour": "blue"})
    assert one_line(exc) == "--set grpc.colour='blue': grpc.colour: unknown key"


@pytest.mark.parametrize(
    ("dotted", "says"),
    [
        ("names.x", "names is a list, not a mapping"),
        ("sensor.x", "sensor is a str"),
        ("grpc..mode", "empty part"),
    ],
)
def test_override_through_a_value_or_an_empty_part_is_one_line(tmp_path, dotted, says):
    p = write(tmp_path, "names: [a]\nsensor: front\n")

    class M(WithOptional):
        sensor: str = "front"

    with pytest.raises(ConfigError) as exc:
        load(M, p, {dotted: 1})
    assert str(p) in one_line(exc) and says in one_line(exc)


@pytest.mark.parametrize(
    ("item", "expected"),
    [("grpc.mode=serve", ("grpc.mode", "serve")), ("a=[1, 2]", ("a", [1, 2])), ("k=", ("k", None))],
)
def test_parse_override_reads_the_value_as_yaml(item, expected):
    assert parse_override(item) == expected


@pytest.mark.parametrize("item", ["no-equals", "=5", "k=[1, 2"])
def test_parse_override_rejects_a_malformed_item_in_one_line(item):
    with pytest.raises(ConfigError) as exc:
        parse_override(item)
    assert item in one_line(exc)


def test_bad_yaml_names_the_line_and_column(tmp_path):
    p = write(tmp_path, "a: 1\nb: [1, 2\nc: 3\n")
    with pytest.raises(ConfigError) as exc:
        load(Settings, p)
    assert re.match(rf"{re.escape(str(p))}: cannot read YAML at line \d+, column \d+: ", one_line(exc))


def test_each_loader_names_its_own_error_and_file(tmp_path):
    """Mounts, scenarios and training configs go through the same loader: same one-line form."""
    from forksense.lidar.mounts import MountsError, load_mounts
    from forksense.scenario import ScenarioError, load_scenario
    from models.config import load_config

    p = write(tmp_path, "nonsense_key: 1\n")
    for loader, error in (
        (load_mounts, MountsError),
        (load_scenario, ScenarioError),
        (load_config, ConfigError),
    ):
        with pytest.raises(error) as exc:
            loader(p)
        assert one_line(exc).startswith(f"{p}: ") and "nonsense_key: unknown key" in one_line(exc)
