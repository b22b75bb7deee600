"""The stream table (docs/design.md, Streams): every key expression, its message, rate and QoS, in one place.

Health checks, the recorder, `forksense top`, the budget tests and the README's table all read STREAMS;
the keys that are not streams (the sensor metadata queryable, the CAN-over-Zenoh bus) are in KEYS.
Nothing else spells a key template: every key of a vehicle starts `fk/<vehicle>/`, so two trucks on one
Zenoh network share none (tests/common/test_vehicle_keys.py).
"""

from __future__ import annotations

import enum
import functools
import re
import string
from dataclasses import dataclass

from google.protobuf.message import Message

from forksense.contracts import messages as m


class Qos(enum.Enum):
    LATEST = "latest-wins"  # ring channel of `depth` per consumer, congestion control DROP
    BLOCK = "block"  # congestion control BLOCK, high priority, express (control and safety)
    BEST_EFFORT = "best-effort"  # default QoS, small messages (health, ground truth)


class _Template:
    """A key template with {fields}; `format` fills them all or names the missing ones."""

    name: str
    key: str

    @functools.cached_property
    def fields(self) -> tuple[str, ...]:
        return tuple(f for _, f, _, _ in string.Formatter().parse(self.key) if f)

    def format(self, **values: str) -> str:
        missing = [f for f in self.fields if f not in values]
        if missing:
            raise KeyError(f"{self.name!r} needs {missing} to form its key {self.key!r}")
        return self.key.format(**{f: values[f] for f in self.fields})


@dataclass(frozen=True)
class Key(_Template):
    """A key that is not a stream of messages: a queryable, or the CAN bus's per-channel prefix."""

    name: str
    key: str  # template with {vehicle} and others
    what: str


@dataclass(frozen=True)
class Stream(_Template):
    name: str
    key: str  # template with {vehicle}, {sensor}, {service}
    message: type[Message]
    rate_hz: float
    qos: Qos
    producer: str
    record: bool
    shm: bool = False
    depth: int = 2  # ring-channel depth of each consumer

    def wildcard(self, vehicle: str = "*") -> str:
        """Key expression that matches this stream for every sensor/service of a vehicle."""
        return self.key.format(**{f: ("*" if f != "vehicle" else vehicle) for f in self.fields})

    def pattern(self) -> re.Pattern[str]:
        return self._pattern

    @functools.cached_property
    def _pattern(self) -> re.Pattern[str]:  # built once: match() runs for every tapped message
        regex = re.escape(self.key)
        for f in self.fields:
            regex = regex.replace(re.escape("{" + f + "}"), f"(?P<{f}>[^/]+)")
        return re.compile(f"^{regex}$")

    @property
    def period_ms(self) -> float:
        return 1000.0 / self.rate_hz


STREAMS: tuple[Stream, ...] = (
    Stream("scan", "fk/{vehicle}/lidar/{sensor}/scan", m.LidarScan, 10, Qos.LATEST, "ingest", True, True),
    Stream("frame", "fk/{vehicle}/lidar/{sensor}/frame", m.Frame, 10, Qos.LATEST, "preprocess", False, True),
    Stream(
        "segmentation",
        "fk/{vehicle}/perception/{sensor}/segmentation",
        m.Segmentation,
        10,
        Qos.LATEST,
        "inference",
        True,
        True,
    ),
    Stream("safety_command", "fk/{vehicle}/safety/command", m.SafetyCommand, 50, Qos.BLOCK, "safety", True),
    Stream("vehicle_state", "fk/{vehicle}/vehicle/state", m.VehicleState, 50, Qos.BLOCK, "safety", True),
    Stream("sim_pose", "fk/{vehicle}/sim/vehicle/pose", m.VehicleState, 50, Qos.BLOCK, "vehicle-sim", True),
    Stream("health", "fk/{vehicle}/health/{service}", m.Health, 1, Qos.BEST_EFFORT, "every service", True),
    Stream(
        "sim_truth", "fk/{vehicle}/sim/truth/{sensor}", m.GroundTruth, 10, Qos.LATEST, "ingest", True, True
    ),
)

BY_NAME: dict[str, Stream] = {s.name: s for s in STREAMS}

KEYS: tuple[Key, ...] = (
    Key("sensor_info", "fk/{vehicle}/lidar/{sensor}/info", "queryable: the sensor's metadata JSON (ingest)"),
    # ZenohBus (node/can/zenoh_bus.py) puts each frame on `<this key>/<frame id in hex>`
    Key("can", "fk/{vehicle}/can/{channel}", "CAN over Zenoh: one bus channel, one key per frame id below"),
)
KEY_BY_NAME: dict[str, Key] = {k.name: k for k in KEYS}

SENSOR_INFO_KEY = KEY_BY_NAME["sensor_info"].key
CAN_KEY_PREFIX = KEY_BY_NAME["can"].key.removesuffix("/{channel}")  # fk/{vehicle}/can


def stream(name: str) -> Stream:
    try:
        return BY_NAME[name]
    except KeyError:
        raise KeyError(f"unknown stream {name!r}; known: {sorted(BY_NAME)}") from None


def key(name: str, **values: str) -> str:
    """The concrete key of a stream or of a KEYS entry, e.g. key("sensor_info", vehicle=v, sensor=s)."""
    template: _Template | None = BY_NAME.get(name) or KEY_BY_NAME.get(name)
    if template is None:
        raise KeyError(f"unknown key {name!r}; known: {sorted(BY_NAME) + sorted(KEY_BY_NAME)}")
    return template.format(**values)


def can_prefix(vehicle: str) -> str:
    """The CAN-over-Zenoh prefix of a vehicle, `fk/<vehicle>/can`: a bus channel is one level below."""
    return CAN_KEY_PREFIX.format(vehicle=vehicle)


def match(key: str) -> tuple[Stream, dict[str, str]] | None:
    """The stream a concrete key belongs to, with the template fields it carries (a fresh dict)."""
    hit = _match(key)
    return None if hit is None else (hit[0], dict(hit[1]))


@functools.lru_cache(maxsize=4096)  # a vehicle has a few dozen keys; the recorder asks per message
def _match(key: str) -> tuple[Stream, tuple[tuple[str, str], ...]] | None:
    for s in STREAMS:
        hit = s.pattern().match(key)
        if hit:
            return s, tuple(hit.groupdict().items())
    return None


def recorded() -> list[Stream]:
    return [s for s in STREAMS if s.record]


def markdown_table() -> str:
    """The README's stream table, generated from STREAMS."""
    rows = ["| key | message | rate | producer | QoS | recorded | SHM |", "|---|---|---|---|---|---|---|"]
    for s in STREAMS:
        rows.append(
            f"| `{s.key}` | {s.message.DESCRIPTOR.name} | {s.rate_hz:g} Hz | {s.producer} | {s.qos.value} | "
            f"{'yes' if s.record else 'no'} | {'yes' if s.shm else 'no'} |"
        )
    return "\n".join(rows)


README_BEGIN, README_END = "<!-- streams:begin -->", "<!-- streams:end -->"


def readme_with_table(text: str) -> str:
    """README text with the generated stream table between its markers."""
    head, _, rest = text.partition(README_BEGIN)
    _, _, tail = rest.partition(README_END)
    return f"{head}{README_BEGIN}\n{markdown_table()}\n{README_END}{tail}"


if __name__ == "__main__":  # python -m forksense.contracts.topics README.md: refresh the README's table
    import sys
    from pathlib import Path

    for arg in sys.argv[1:]:
        p = Path(arg)
        p.write_text(readme_with_table(p.read_text()))
