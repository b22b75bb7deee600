"""forksense.contracts.topics: the stream table and the rules docs/design.md sets for it."""

import re

import pytest
from google.protobuf.message import Message

from forksense.contracts import topics
from forksense.contracts.topics import STREAMS, Qos

VALUES = {"vehicle": "fk1", "sensor": "front", "service": "preprocess_front"}
SENSOR_STREAMS = {"scan", "frame"}  # the 4-8 MB streams (docs/design.md, Streams)


def test_names_and_key_templates_are_unique():
    assert len({s.name for s in STREAMS}) == len(STREAMS)
    assert len({s.key for s in STREAMS}) == len(STREAMS)
    assert set(topics.BY_NAME) == {s.name for s in STREAMS}


@pytest.mark.parametrize("s", STREAMS, ids=lambda s: s.name)
def test_every_stream_is_well_formed(s):
    assert s.key.startswith("fk/{vehicle}/"), "every key is scoped by the vehicle"
    assert set(s.fields) <= {"vehicle", "sensor", "service"}
    assert len(set(s.fields)) == len(s.fields)
    assert re.fullmatch(r"[a-z0-9_/{}]+", s.key) and "//" not in s.key and not s.key.endswith("/")
    assert issubclass(s.message, Message) and "header" in s.message.DESCRIPTOR.fields_by_name
    assert s.rate_hz > 0 and s.period_ms == pytest.approx(1000 / s.rate_hz)
    assert isinstance(s.qos, Qos) and s.producer
    if s.qos is Qos.LATEST:
        assert 1 <= s.depth <= 2, "latest-wins streams use a ring channel of depth 1-2"


def test_no_key_of_one_stream_matches_another_template():
    for s in STREAMS:
        concrete = s.format(**VALUES)
        assert [t.name for t in STREAMS if t.pattern().match(concrete)] == [s.name]


@pytest.mark.parametrize("name", sorted(SENSOR_STREAMS))
def test_sensor_streams_are_latest_wins_over_shared_memory(name):
    s = topics.stream(name)
    assert s.qos is Qos.LATEST and s.shm and "{sensor}" in s.key


@pytest.mark.parametrize("name", ["safety_command", "vehicle_state"])
def test_control_streams_block(name):
    assert topics.stream(name).qos is Qos.BLOCK


def test_design_table_rows():
    expected = {
        "scan": ("fk/{vehicle}/lidar/{sensor}/scan", "LidarScan", 10),
        "frame": ("fk/{vehicle}/lidar/{sensor}/frame", "Frame", 10),
        "segmentation": ("fk/{vehicle}/perception/{sensor}/segmentation", "Segmentation", 10),
        "safety_command": ("fk/{vehicle}/safety/command", "SafetyCommand", 50),
        "vehicle_state": ("fk/{vehicle}/vehicle/state", "VehicleState", 50),
        "health": ("fk/{vehicle}/health/{service}", "Health", 1),
        "sim_truth": ("fk/{vehicle}/sim/truth/{sensor}", "GroundTruth", 10),
    }
    for name, (key, message, rate) in expected.items():
        s = topics.stream(name)
        assert (s.key, s.message.DESCRIPTOR.name, s.rate_hz) == (key, message, rate)
    assert topics.stream("segmentation").qos is Qos.LATEST


@pytest.mark.parametrize("s", STREAMS, ids=lambda s: s.name)
def test_match_inverts_format(s):
    values = {f: VALUES[f] for f in s.fields}
    hit = topics.match(s.format(**values))
    assert hit is not None and hit[0] is s and hit[1] == values


def test_format_ignores_extra_fields_and_names_missing_ones():
    s = topics.stream("scan")
    assert s.format(vehicle="v", sensor="rear_down", service="x") == "fk/v/lidar/rear_down/scan"
    with pytest.raises(KeyError, match="sensor"):
        s.format(vehicle="v")


@pytest.mark.parametrize(
    "key",
    ["fk/fk1/lidar/front/scan/extra", "fk/fk1/lidar/a/b/scan", "xx/fk1/lidar/front/scan", "fk/fk1", ""],
)
def test_match_rejects_foreign_keys(key):
    assert topics.match(key) is None


def test_wildcard():
    assert topics.stream("scan").wildcard() == "fk/*/lidar/*/scan"
    assert topics.stream("health").wildcard("fk2") == "fk/fk2/health/*"
    assert topics.stream("safety_command").wildcard("fk1") == "fk/fk1/safety/command"


def test_unknown_stream_names_the_known_ones():
    with pytest.raises(KeyError, match="scan"):
        topics.stream("nope")


def test_recorded():
    assert topics.recorded() == [s for s in STREAMS if s.record]
    assert {"scan", "segmentation", "safety_command", "health"} <= {s.name for s in topics.recorded()}


def test_markdown_table_lists_every_stream_once():
    lines = topics.markdown_table().splitlines()
    assert lines[0].startswith("| key |") and set(lines[1]) <= {"|", "-"}
    rows = lines[2:]
    assert len(rows) == len(STREAMS)
    for s, row in zip(STREAMS, rows, strict=True):
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[0] == f"`{s.key}`" and cells[1] == s.message.DESCRIPTOR.name
        assert cells[4] == s.qos.value and cells[6] == ("yes" if s.shm else "no")


def test_match_is_cached_but_hands_out_its_own_fields_dict():
    first = topics.match("fk/fk1/lidar/front/scan")
    first[1]["sensor"] = "changed by a caller"
    again = topics.match("fk/fk1/lidar/front/scan")
    assert again[0].name == "scan" and again[1] == {"vehicle": "fk1", "sensor": "front"}
    assert topics.match("fk/fk1/lidar/front/scan/extra") is None
