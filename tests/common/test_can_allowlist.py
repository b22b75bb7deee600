"""Send/receive allowlists from the DBC, swept over the whole CAN id space."""

import can
import pytest

from forksense.can import allowlist, dbc

DB = dbc.load_database()
SAFETY_SEND = allowlist.send_allowlist(DB, dbc.SAFETY_NODE)
SAFETY_RECV = allowlist.receive_allowlist(DB, dbc.SAFETY_NODE)
VEHICLE_SEND = allowlist.send_allowlist(DB, dbc.VEHICLE_NODE)


def msg(can_id: int, extended: bool = False, length: int = 8, **kw) -> can.Message:
    return can.Message(arbitration_id=can_id, is_extended_id=extended, data=bytes(length), **kw)


def test_sweep_all_standard_ids():
    allowed = [i for i in range(0x800) if SAFETY_SEND.allows(msg(i))]
    assert allowed == [0x100]
    assert [i for i in range(0x800) if VEHICLE_SEND.allows(msg(i))] == [0x200, 0x201]
    # VehicleState and the operator's OperatorReset: both the truck controller's, both received
    assert [i for i in range(0x800) if SAFETY_RECV.allows(msg(i))] == [0x200, 0x201]


def test_sweep_extended_ids_around_and_equal_to_ids_in_use():
    # the ids of the DBC as 29-bit ids, their neighbours, and a stride over the 29-bit space
    ids = {i + d for i in (0x100, 0x200, 0x201) for d in range(-3, 4)} | set(range(0, 1 << 29, 1 << 17))
    assert not [i for i in ids if SAFETY_SEND.allows(msg(i, extended=True))]


@pytest.mark.parametrize("length", [0, 1, 7])
def test_wrong_length_rejected(length):
    assert not SAFETY_SEND.allows(msg(0x100, length=length))


@pytest.mark.parametrize("kw", [{"is_remote_frame": True}, {"is_error_frame": True}, {"is_fd": True}])
def test_special_frames_rejected(kw):
    m = (
        msg(0x100, **kw)
        if "is_remote_frame" not in kw
        else can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True, dlc=8)
    )
    assert not SAFETY_SEND.allows(m)


def test_check_send_raises_with_id():
    allowlist.check_send(SAFETY_SEND, msg(0x100))
    with pytest.raises(allowlist.NotAllowedError, match="0x200"):
        allowlist.check_send(SAFETY_SEND, msg(0x200))
    with pytest.raises(allowlist.NotAllowedError, match="extended"):
        allowlist.check_send(SAFETY_SEND, msg(0x100, extended=True))
    assert SAFETY_SEND.ids() == {0x100}
