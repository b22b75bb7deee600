"""The DBC and its codec (forksense/can/dbc.py): layout, enums, strict encode, checked decode."""

import cantools
import pytest

from forksense.can import dbc, e2e
from forksense.can.dbc import (
    CanCodec,
    Direction,
    FrameError,
    Reason,
    ResetFrame,
    ResetRequest,
    SafetyFrame,
    SafetyState,
    VehicleFrame,
)

DB = dbc.load_database()
CODEC = CanCodec(DB)


def safety(**kw) -> SafetyFrame:
    base = dict(
        state=SafetyState.SLOW,
        speed_cap_mps=0.5,
        nearest_obstacle_m=3.3,
        nearest_obstacle_class=4,
        nearest_person_m=None,
        reason=Reason.OBSTACLE_SLOW | Reason.RELEASE_HOLD,
        perception_age_ms=133.0,
        counter=6,
    )
    return SafetyFrame(**{**base, **kw})


def test_messages_ids_and_cycle_times():
    assert [(m.name, m.frame_id, m.length, m.is_extended_frame, m.cycle_time) for m in DB.messages] == [
        ("SafetyCommand", 0x100, 8, False, 20),
        ("VehicleState", 0x200, 8, False, 20),
        ("OperatorReset", 0x201, 8, False, 20),
    ]
    assert CODEC.timeout_ms(CODEC.safety) == 100
    assert CODEC.timeout_ms(CODEC.reset) == 100
    ids = {CODEC.data_id(m) for m in DB.messages}
    assert len(ids) == 3  # a frame of one message never passes the CRC check of another


@pytest.mark.parametrize("request_", list(ResetRequest))
def test_reset_roundtrip(request_):
    data = CODEC.encode_reset(ResetFrame(request_, counter=9))
    assert CODEC.decode_reset(data) == ResetFrame(request_, 9)
    assert e2e.frame_crc(CODEC.data_id(CODEC.reset), data) == data[0]
    assert data[1] >> 4 == int(request_) and data[2:] == bytes(6)


def raw_reset(request_raw: int) -> bytes:
    data = bytearray(8)
    data[1] = (request_raw << 4) | 5
    return e2e.protect(CODEC.data_id(CODEC.reset), bytes(data))


def test_reset_request_needs_two_bit_changes_from_none_and_from_a_stuck_nibble():
    reset = int(ResetRequest.RESET)
    for base in (int(ResetRequest.NONE), 0xF):
        assert bin(reset ^ base).count("1") >= 2
        for bit in range(4):  # one flipped bit of the idle value, or of all ones
            assert base ^ (1 << bit) != reset


@pytest.mark.parametrize("request_raw", [v for v in range(16) if v not in (0, 10)])
def test_decode_refuses_every_other_request_value(request_raw):
    """Stuck-at-one nibble (15), one flipped bit of NONE (1, 2, 4, 8) or of RESET (2, 8, 11, 14), and
    every other value: neither NONE nor RESET, a FrameError (values above 10 also fail the range)."""
    with pytest.raises(FrameError, match="Request"):
        CODEC.decode_reset(raw_reset(request_raw))
    assert CODEC.decode_reset(raw_reset(10)).request is ResetRequest.RESET


def test_reset_frame_of_another_length_is_refused():
    with pytest.raises(FrameError):
        CODEC.decode_reset(bytes(2))


def test_safety_roundtrip_rounds_conservatively():
    data = CODEC.encode_safety(safety())
    out = CODEC.decode_safety(data)
    assert out.state is SafetyState.SLOW and out.counter == 6
    assert out.speed_cap_mps == pytest.approx(0.5)
    assert out.nearest_obstacle_m == pytest.approx(3.2)  # floor to 0.4 m: never reports more room
    assert out.nearest_person_m is None and out.nearest_obstacle_class == 4
    assert out.perception_age_ms == 200.0  # ceil to 100 ms: never reports younger data
    assert out.reason == Reason.OBSTACLE_SLOW | Reason.RELEASE_HOLD
    assert e2e.frame_crc(CODEC.data_id(CODEC.safety), data) == data[0]


def test_safety_saturates_far_and_old():
    out = CODEC.decode_safety(CODEC.encode_safety(safety(nearest_obstacle_m=80.0, perception_age_ms=9e9)))
    assert out.nearest_obstacle_m is None and out.perception_age_ms == 6300.0
    # every accepted age (the CPU profile's segmentations: 5000 ms) is carried, not saturated
    assert CODEC.decode_safety(CODEC.encode_safety(safety(perception_age_ms=5000))).perception_age_ms == 5000


def test_strict_encode_rejects_out_of_range():
    with pytest.raises(cantools.database.EncodeError):
        CODEC.encode_vehicle(VehicleFrame(speed_mps=5.5, steering_angle_rad=0.0, direction=Direction.FORWARD))
    with pytest.raises(cantools.database.EncodeError):
        CODEC.encode_safety(safety(reason=1 << 17))


def test_vehicle_roundtrip():
    f = VehicleFrame(speed_mps=1.234, steering_angle_rad=-0.3141, direction=Direction.REVERSE, counter=14)
    out = CODEC.decode_vehicle(CODEC.encode_vehicle(f))
    assert (out.direction, out.counter) == (Direction.REVERSE, 14)
    assert out.speed_mps == pytest.approx(1.234) and out.steering_angle_rad == pytest.approx(-0.3141)


def raw_vehicle(speed_raw: int, steer_raw: int, direction: int) -> bytes:
    data = bytearray(8)
    data[1] = direction << 4
    data[2:4] = speed_raw.to_bytes(2, "little")
    data[4:6] = steer_raw.to_bytes(2, "little", signed=True)
    return e2e.protect(CODEC.data_id(CODEC.vehicle), bytes(data))


@pytest.mark.parametrize(
    ("speed_raw", "steer_raw", "direction", "ok"),
    [
        (5000, 0, 1, True),
        (5001, 0, 1, False),  # speed one step over 5 m/s
        (0, 16000, 3, True),
        (0, 16001, 2, False),  # steering one step over 1.6 rad
        (0, -16001, 2, False),
        (0, 0, 0, False),  # direction 0 is not in the value table
    ],
)
def test_decode_checks_ranges(speed_raw, steer_raw, direction, ok):
    data = raw_vehicle(speed_raw, steer_raw, direction)
    if ok:
        CODEC.decode_vehicle(data)
    else:
        with pytest.raises(FrameError):
            CODEC.decode_vehicle(data)


@pytest.mark.parametrize("state_raw", [0, 5, 6, 7])
def test_decode_rejects_invalid_state(state_raw):
    data = bytearray(CODEC.encode_safety(safety()))
    data[1] = (data[1] & 0x8F) | (state_raw << 4)
    with pytest.raises(FrameError):
        CODEC.decode_safety(bytes(data))


def test_decode_rejects_wrong_length():
    with pytest.raises(FrameError):
        CODEC.decode_safety(bytes(7))


def test_reason_enum_matches_dbc_value_table_and_proto_state():
    from forksense.contracts.messages import SafetyState as PbState

    assert len(Reason) == 17
    for s in SafetyState:
        assert PbState.Value(f"SAFETY_STATE_{s.name}") == int(s)


def bad_db(tmp_path, old: str, new: str):
    path = tmp_path / "bad.dbc"
    path.write_text(dbc.DBC_PATH.read_text().replace(old, new))
    return path


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ('4096 "RELEASE_HOLD"', '4096 "HOLD"'),
        ('3 "STOP"', '3 "HALT"'),
        ('3 "STANDSTILL"', '3 "PARKED"'),
        (
            'SG_ AliveCounter : 8|4@1+ (1,0) [0|14] "" forksense_safety',
            'SG_ AliveCounter : 48|4@1+ (1,0) [0|14] "" forksense_safety',
        ),
        ('BA_ "E2EDataId" BO_ 512 4354;', ""),
        ('10 "RESET"', '9 "RESET"'),
    ],
)
def test_load_rejects_a_dbc_that_drifted(tmp_path, old, new):
    with pytest.raises(dbc.DbcError):
        dbc.load_database(bad_db(tmp_path, old, new))
