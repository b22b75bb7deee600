"""forksense.contracts.codec split payloads: arrays in the payload's tail, views on receive, checked input."""

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forksense.contracts import codec
from forksense.contracts.messages import Frame, GroundTruth, Header, LidarScan, Segmentation, Tensor

DTYPES = ["u1", "u2", "u4", "u8", "i1", "i2", "i4", "i8", "f2", "f4", "f8", "?"]
PREFIX = struct.Struct("<4sI")


def sample(dtype: str, shape: tuple[int, ...], seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if dtype == "?":
        return rng.random(shape) < 0.5
    return rng.uniform(-100 if dtype[0] != "u" else 0, 100, shape).astype(dtype)


def frame_split(**arrays) -> codec.Split:
    return codec.split(Frame(header=Header(seq=7, valid=True), sensor="front"), arrays)


def through_wire(s: codec.Split, message_type=Frame):
    return codec.decode(message_type, codec.encode(s))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", [(), (0,), (1,), (7,), (3, 5), (2, 0, 3), (2, 3, 4)], ids=str)
def test_round_trip_every_dtype_and_shape(dtype, shape):
    a = sample(dtype, shape)
    got = through_wire(frame_split(input=a))
    back = codec.from_tensor(got.input, a.dtype, shape)
    assert back.dtype == a.dtype and back.shape == shape
    np.testing.assert_array_equal(back, a)


def test_several_arrays_keep_their_own_bytes_and_the_message_its_fields():
    a, m, x = sample("f4", (8, 4, 16)), sample("u1", (4, 16)), sample("f4", (3, 4, 16), 1)
    got = through_wire(frame_split(input=a, valid_mask=m, xyz_m=x))
    assert isinstance(got, codec.Split) and sorted(got.tail) == ["input", "valid_mask", "xyz_m"]
    assert got.header.seq == 7 and got.sensor == "front" and got.HasField("header")
    for name, arr in (("input", a), ("valid_mask", m), ("xyz_m", x)):
        np.testing.assert_array_equal(codec.from_tensor(getattr(got, name)), arr)


def test_layout_is_the_documented_one():
    """FKS1, uint32 message length, message, zero padding to 64, then each array 64-aligned."""
    a, m = np.arange(10, dtype=np.float32), np.arange(5, dtype=np.uint8)
    payload = codec.encode(frame_split(input=a, valid_mask=m))
    magic, n = PREFIX.unpack_from(payload)
    assert magic == b"FKS1"
    head = Frame.FromString(payload[8 : 8 + n])
    assert head.input.in_tail and head.input.data == b"" and list(head.input.shape) == [10]
    tail = -(-(8 + n) // 64) * 64
    assert payload[8 + n : tail] == bytes(tail - 8 - n)
    assert head.input.tail_offset == 0 and head.valid_mask.tail_offset == 64
    assert payload[tail : tail + 40] == a.tobytes()
    assert payload[tail + 64 : tail + 69] == m.tobytes()
    assert len(payload) == tail + 69


def test_received_arrays_are_read_only_views_of_the_payload():
    a = sample("f4", (16, 16))
    payload = codec.encode(frame_split(input=a))
    got = codec.decode(Frame, payload)
    arr = codec.from_tensor(got.input)
    assert not arr.flags.writeable
    assert isinstance(got.input, codec.TensorView) and isinstance(got.input.data, memoryview)
    assert got.input.data.obj is payload  # no copy: the array reads the received bytes


def test_the_sender_does_not_copy_until_encode():
    a = np.zeros(4, np.float32)
    s = frame_split(input=a)
    np.testing.assert_array_equal(codec.from_tensor(s.input), a)  # a Split reads the same before sending
    a[0] = 5  # the documented contract: the arrays must not change until encoded; encode takes them then
    assert codec.from_tensor(through_wire(s).input)[0] == 5


def test_non_contiguous_and_big_endian_arrays_are_packed():
    a = np.arange(24, dtype=">i4").reshape(4, 6)[:, ::2].T
    np.testing.assert_array_equal(codec.from_tensor(through_wire(frame_split(input=a)).input), a)


def test_split_refuses_a_field_that_is_not_a_tensor():
    with pytest.raises(ValueError, match="no Tensor field 'sensor'"):
        frame_split(sensor=np.zeros(2))
    with pytest.raises(codec.PayloadError, match="unsupported dtype"):
        frame_split(input=np.zeros(2, np.complex64))


@pytest.mark.parametrize(
    ("message_type", "field"),
    [(LidarScan, "range_mm"), (Segmentation, "point_labels"), (GroundTruth, "labels"), (Frame, "xyz_m")],
)
def test_every_message_with_tensors_can_travel_split(message_type, field):
    a = sample("u1", (3, 4))
    got = through_wire(codec.split(message_type(header=Header()), {field: a}), message_type)
    np.testing.assert_array_equal(codec.from_tensor(getattr(got, field)), a)


def test_plain_and_split_tensors_mix_and_absent_tensors_are_empty():
    msg = Frame(header=Header())
    codec.to_tensor(np.ones(3, np.uint8), msg.valid_mask)  # plain, in protobuf
    got = through_wire(codec.split(msg, {"input": np.zeros(2, np.float32)}))
    assert list(codec.from_tensor(got.valid_mask)) == [1, 1, 1]
    assert codec.is_empty(got.xyz_m) and not codec.is_empty(got.input)


def test_a_split_without_arrays_still_decodes():
    got = codec.decode(Frame, codec.encode(codec.split(Frame(header=Header(seq=3)), {})))
    assert got.header.seq == 3


def test_message_of_unwraps_both_forms():
    s = frame_split(input=np.zeros(2, np.float32))
    assert isinstance(codec.message_of(s), Frame)
    plain = Frame(header=Header())
    assert codec.message_of(plain) is plain
    assert "Split(Frame" in repr(s)


def test_the_bare_message_of_a_split_is_refused_by_from_tensor():
    got = through_wire(frame_split(input=np.zeros(2, np.float32)))
    with pytest.raises(codec.PayloadError, match="tail"):
        codec.from_tensor(got.message.input)


# -- bad payloads: each is a PayloadError, never anything else ------------------------------------------
def good_payload() -> bytes:
    return codec.encode(frame_split(input=np.arange(32, dtype=np.float32), valid_mask=np.ones(8, np.uint8)))


def with_head(head: Frame, tail_len: int = 256) -> bytes:
    h = head.SerializeToString()
    pad = -(-(8 + len(h)) // 64) * 64 - 8 - len(h)
    return PREFIX.pack(b"FKS1", len(h)) + h + bytes(pad) + bytes(tail_len)


def tail_tensor(**kw) -> Frame:
    f = Frame(header=Header())
    f.input.CopyFrom(Tensor(dtype=codec.pb.DTYPE_FLOAT32, shape=[4], in_tail=True, **kw))
    return f


@pytest.mark.parametrize(
    ("payload", "match"),
    [
        (b"FKS1", "shorter than its prefix"),
        (b"FKS1\x00\x00", "shorter than its prefix"),
        (PREFIX.pack(b"FKS1", 1000) + b"x" * 10, "claims a 1000-byte message"),
        (PREFIX.pack(b"FKS1", 3) + b"\xff\xff\xff", "cannot decode Frame"),
        (with_head(Frame()), "without a header"),
        (with_head(tail_tensor(tail_offset=250)), "run past"),
        (with_head(tail_tensor(tail_offset=2**63)), "run past"),
        (with_head(tail_tensor(data=b"x" * 16)), "both in data and in the tail"),
        (
            with_head(Frame(header=Header(), input=Tensor(dtype=99, shape=[1], in_tail=True))),
            "unknown dtype",
        ),
        (Frame(header=Header(), input=Tensor(dtype=10, in_tail=True)).SerializeToString(), "plain"),
    ],
    ids=["magic only", "short prefix", "long head", "garbage head", "no header", "offset past end",
         "huge offset", "data and tail", "bad dtype", "tail in plain"],
)  # fmt: skip
def test_malformed_split_payloads_are_payload_errors(payload, match):
    with pytest.raises(codec.PayloadError, match=match):
        codec.decode(Frame, payload)


def test_a_truncated_split_payload_is_a_payload_error_at_every_length():
    payload = good_payload()
    for n in range(len(payload)):
        try:
            got = codec.decode(Frame, payload[:n])
        except codec.PayloadError:
            continue
        # a cut that keeps every array whole (only padding lost) is still a complete message
        assert codec.from_tensor(got.input).size == 32


def test_a_shape_that_does_not_match_is_a_payload_error_at_the_reader():
    got = codec.decode(Frame, good_payload())
    with pytest.raises(codec.PayloadError, match="shape"):
        codec.from_tensor(got.input, np.float32, (33,))
    with pytest.raises(codec.PayloadError, match="dtype"):
        codec.from_tensor(got.valid_mask, np.float32)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400), st.integers(0, 400))
def test_fuzzed_split_payloads_raise_only_payload_errors(noise, at):
    payload = bytearray(good_payload())
    at = min(at, len(payload))
    payload[at : at + len(noise)] = noise
    payload[:4] = b"FKS1"
    try:
        got = codec.decode(Frame, bytes(payload))
    except codec.PayloadError:
        return
    for name in ("input", "valid_mask", "xyz_m"):
        try:
            codec.from_tensor(getattr(got, name))
        except codec.PayloadError:
            pass
