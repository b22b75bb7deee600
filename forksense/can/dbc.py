"""The CAN interface of forksense, read from proto/forksense.dbc (the only definition of the frames).

Holds the enums shared with the DBC (State, Direction, Reason bit flags, ResetRequest: checked against
the DBC's value tables when it is loaded), and `CanCodec`, which encodes frames through cantools with
`strict=True` and E2E protection, and decodes received payloads with an explicit range check (cantools
does not check ranges on decode). Pure: no bus, no clock. cantools is imported when a database is
loaded, so the enums can be imported by pure modules cheaply.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from forksense.can import e2e
from forksense.paths import DBC_PATH

SAFETY_NODE = "forksense_safety"
VEHICLE_NODE = "vehicle_controller"
SAFETY_COMMAND = "SafetyCommand"
VEHICLE_STATE = "VehicleState"
OPERATOR_RESET = "OperatorReset"
DIST_NONE_M = 50.8  # NearestObstacleDist / NearestPersonDist value meaning "none within the fields"
DIST_STEP_M = 0.4
AGE_MAX_MS = 6300.0  # above every accepted age (the CPU profile's segmentations: 5000 ms)
AGE_STEP_MS = 100.0


class SafetyState(enum.IntEnum):
    """Ordered by restrictiveness: a larger value is never less restrictive (FAULT is a latched STOP)."""

    DRIVE = 1
    SLOW = 2
    STOP = 3
    FAULT = 4


class Direction(enum.IntEnum):
    FORWARD = 1
    REVERSE = 2
    STANDSTILL = 3


class ResetRequest(enum.IntEnum):
    """OperatorReset.Request: RESET is two bits away from NONE and from all ones (a stuck nibble)."""

    NONE = 0
    RESET = 0b1010


class Reason(enum.IntFlag):
    NO_INPUT = 1 << 0
    STALE_INPUT = 1 << 1
    INVALID_INPUT = 1 << 2
    SENSOR_UNCOVERED = 1 << 3
    VEHICLE_STATE_BAD = 1 << 4
    UPSTREAM_UNHEALTHY = 1 << 5
    CONFIG_ERROR = 1 << 6
    INTERNAL_ERROR = 1 << 7
    OBSTACLE_STOP = 1 << 8
    OBSTACLE_SLOW = 1 << 9
    PERSON_STOP = 1 << 10
    PERSON_SLOW = 1 << 11
    RELEASE_HOLD = 1 << 12
    OVERSPEED = 1 << 13
    SEMANTICS_STALE = 1 << 14
    SENSOR_BLIND = 1 << 15
    DEADLINE_MISS = 1 << 16


class DbcError(ValueError):
    """The DBC file does not match what the code relies on."""


class FrameError(ValueError):
    """A received payload that cannot be used (length, unknown value, out-of-range signal)."""


@dataclass(frozen=True)
class SafetyFrame:
    state: SafetyState
    speed_cap_mps: float
    nearest_obstacle_m: float | None
    nearest_obstacle_class: int
    nearest_person_m: float | None
    reason: Reason
    perception_age_ms: float
    counter: int = 0


@dataclass(frozen=True)
class ResetFrame:
    request: ResetRequest
    counter: int = 0


@dataclass(frozen=True)
class VehicleFrame:
    speed_mps: float
    steering_angle_rad: float
    direction: Direction
    counter: int = 0


def _check_choices(message: Any, signal: str, enum_type: type[enum.Enum]) -> None:
    choices = {int(k): str(v) for k, v in (message.get_signal_by_name(signal).choices or {}).items()}
    expected = {int(m.value): m.name for m in enum_type}
    if choices != expected:
        raise DbcError(f"{message.name}.{signal} value table {choices} != {enum_type.__name__} {expected}")


def _check_e2e_layout(message: Any) -> None:
    crc = message.get_signal_by_name("CRC")
    counter = message.get_signal_by_name("AliveCounter")
    if (crc.start, crc.length, counter.start, counter.length) != (0, 8, 8, 4):
        raise DbcError(f"{message.name}: CRC must be bits 0..7 and AliveCounter bits 8..11")
    if "E2EDataId" not in message.dbc.attributes:
        raise DbcError(f"{message.name}: no E2EDataId attribute")


def load_database(path: str | Path = DBC_PATH) -> Any:
    """Load the DBC and check the layout and enums the code relies on."""
    import cantools

    db: Any = cantools.database.load_file(str(path))  # a DBC file: a cantools.database.can.Database
    safety = db.get_message_by_name(SAFETY_COMMAND)
    vehicle = db.get_message_by_name(VEHICLE_STATE)
    reset = db.get_message_by_name(OPERATOR_RESET)
    for message in (safety, vehicle, reset):
        _check_e2e_layout(message)
    _check_choices(safety, "State", SafetyState)
    _check_choices(safety, "Reason", Reason)
    _check_choices(vehicle, "Direction", Direction)
    _check_choices(reset, "Request", ResetRequest)
    return db


def _floor_to(value: float, step: float, top: float) -> float:
    """Round down to the signal resolution (conservative for caps and distances), saturating at `top`."""
    return min(top, math.floor(max(0.0, value) / step + 1e-9) * step)


def _dist_or_none(value: float) -> float | None:
    return None if value >= DIST_NONE_M else float(value)


class CanCodec:
    """Encodes and decodes the forksense frames; E2E CRC and counter are applied here."""

    def __init__(self, db: Any) -> None:
        self.db = db
        self.safety = db.get_message_by_name(SAFETY_COMMAND)
        self.vehicle = db.get_message_by_name(VEHICLE_STATE)
        self.reset = db.get_message_by_name(OPERATOR_RESET)

    @staticmethod
    def data_id(message: Any) -> int:
        return int(message.dbc.attributes["E2EDataId"].value)

    @staticmethod
    def timeout_ms(message: Any) -> int:
        return int(message.dbc.attributes["E2ETimeoutMs"].value)

    def _encode(self, message: Any, signals: dict[str, Any], counter: int) -> bytes:
        raw = message.encode({"CRC": 0, "AliveCounter": counter, **signals}, strict=True)
        return e2e.protect(self.data_id(message), raw)

    def encode_safety(self, frame: SafetyFrame) -> bytes:
        def dist(value: float | None) -> float:
            return DIST_NONE_M if value is None else _floor_to(value, DIST_STEP_M, DIST_NONE_M)

        signals = {
            "State": int(frame.state),
            "SpeedCap": _floor_to(frame.speed_cap_mps, 0.02, 5.0),
            "NearestObstacleDist": dist(frame.nearest_obstacle_m),
            "NearestObstacleClass": frame.nearest_obstacle_class,
            "NearestPersonDist": dist(frame.nearest_person_m),
            "PerceptionAge": min(
                AGE_MAX_MS, math.ceil(max(0.0, frame.perception_age_ms) / AGE_STEP_MS) * AGE_STEP_MS
            ),
            "Reason": int(frame.reason),
        }
        return self._encode(self.safety, signals, frame.counter)

    def encode_vehicle(self, frame: VehicleFrame) -> bytes:
        signals = {
            "Direction": int(frame.direction),
            "Speed": round(frame.speed_mps, 3),
            "SteeringAngle": round(frame.steering_angle_rad, 4),
        }
        return self._encode(self.vehicle, signals, frame.counter)

    def encode_reset(self, frame: ResetFrame) -> bytes:
        return self._encode(self.reset, {"Request": int(frame.request)}, frame.counter)

    def _decode_checked(self, message: Any, payload: bytes) -> dict[str, float]:
        if len(payload) != message.length:
            raise FrameError(f"{message.name}: length {len(payload)} != {message.length}")
        values: dict[str, float] = message.decode(bytes(payload), decode_choices=False, scaling=True)
        for signal in message.signals:
            value = values[signal.name]
            lo, hi = signal.minimum, signal.maximum
            tol = 0.5 * signal.conversion.scale
            if (lo is not None and value < lo - tol) or (hi is not None and value > hi + tol):
                raise FrameError(f"{message.name}.{signal.name} = {value} outside [{lo}, {hi}]")
        return values

    def decode_safety(self, payload: bytes) -> SafetyFrame:
        v = self._decode_checked(self.safety, payload)
        return SafetyFrame(
            state=SafetyState(int(v["State"])),
            speed_cap_mps=float(v["SpeedCap"]),
            nearest_obstacle_m=None
            if v["NearestObstacleDist"] >= DIST_NONE_M
            else float(v["NearestObstacleDist"]),
            nearest_obstacle_class=int(v["NearestObstacleClass"]),
            nearest_person_m=_dist_or_none(v["NearestPersonDist"]),
            reason=Reason(int(v["Reason"])),  # 17 bits, all defined
            perception_age_ms=float(v["PerceptionAge"]),
            counter=int(v["AliveCounter"]),
        )

    def decode_vehicle(self, payload: bytes) -> VehicleFrame:
        v = self._decode_checked(self.vehicle, payload)
        return VehicleFrame(
            speed_mps=float(v["Speed"]),
            steering_angle_rad=float(v["SteeringAngle"]),
            direction=Direction(int(v["Direction"])),
            counter=int(v["AliveCounter"]),
        )

    def decode_reset(self, payload: bytes) -> ResetFrame:
        """Only NONE and RESET: any other Request value (a stuck or flipped bit) is a FrameError."""
        v = self._decode_checked(self.reset, payload)
        request = int(v["Request"])
        if request not in {int(r) for r in ResetRequest}:
            raise FrameError(f"{OPERATOR_RESET}.Request = {request} is neither NONE (0) nor RESET (10)")
        return ResetFrame(ResetRequest(request), int(v["AliveCounter"]))
