"""`forksense echo`'s text form: Tensors shortened to size, dtype and shape, in either wire form."""

import numpy as np

from forksense.contracts import codec
from forksense.contracts.messages import Frame, Header
from services.launcher.view import describe


def received(split: bool):
    msg = Frame(header=Header(seq=4), sensor="front")
    arrays = {"input": np.zeros((2, 3), np.float32)}
    if split:
        return codec.decode(Frame, codec.encode(codec.split(msg, arrays)))
    codec.to_tensor(arrays["input"], msg.input)
    return codec.decode(Frame, codec.encode(msg))


def test_tensors_are_shortened_in_both_wire_forms():
    plain, split = describe(received(False), full=False), describe(received(True), full=False)
    assert "<24 bytes: DTYPE_FLOAT32 [2, 3]>" in plain
    assert "<24 bytes in the tail: DTYPE_FLOAT32 [2, 3]>" in split
    assert 'sensor: "front"' in split and "seq: 4" in split


def test_full_shows_the_tail_bytes_like_a_plain_message():
    assert describe(received(True), full=True) == describe(received(False), full=True)
