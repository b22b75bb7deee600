"""forksense.contracts.codec: Tensor <-> numpy and message decoding, with typed errors."""

import numpy as np
import pytest

from forksense.contracts import codec
from forksense.contracts.messages import Frame, Header, LidarScan, Tensor, pb

DTYPES = ["u1", "u2", "u4", "u8", "i1", "i2", "i4", "i8", "f2", "f4", "f8", "?"]
SHAPES = [(), (0,), (3, 0, 2), (1,), (7,), (2, 3), (2, 3, 4)]


def sample(dtype: str, shape: tuple[int, ...]) -> np.ndarray:
    rng = np.random.default_rng(0)
    if dtype == "?":
        return rng.random(shape) < 0.5
    info = np.iinfo(dtype) if dtype[0] in "ui" else np.finfo(dtype)
    values = rng.uniform(max(info.min, -1e4), min(info.max, 1e4), shape)
    return values.astype(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES, ids=str)
def test_round_trip_every_dtype_and_shape(dtype, shape):
    a = sample(dtype, shape)
    back = codec.from_tensor(codec.to_tensor(a), dtype=a.dtype, shape=shape)
    assert back.dtype == np.dtype(dtype) and back.shape == shape
    np.testing.assert_array_equal(back, a)


@pytest.mark.parametrize("dtype", DTYPES)
def test_round_trip_through_the_wire(dtype):
    a = sample(dtype, (4, 5))
    msg = Frame(header=Header(valid=True))
    codec.to_tensor(a, out=msg.input)
    got = codec.decode(Frame, codec.encode(msg))
    np.testing.assert_array_equal(codec.from_tensor(got.input), a)


def test_every_proto_dtype_code_has_a_numpy_dtype():
    codes = {v.number for v in pb.DType.DESCRIPTOR.values} - {pb.DTYPE_UNSPECIFIED}
    for code in codes:
        assert codec.from_tensor(Tensor(dtype=code, shape=[0], data=b"")).size == 0


@pytest.mark.parametrize("dtype", ["u2", "u4", "u8", "i2", "i4", "i8", "f2", "f4", "f8"])
def test_big_endian_input_is_stored_little_endian(dtype):
    a = sample(dtype, (3, 4))
    t = codec.to_tensor(a.astype(">" + dtype))
    assert t.data == a.astype("<" + dtype).tobytes()
    np.testing.assert_array_equal(codec.from_tensor(t), a)


def test_non_contiguous_input_is_packed_in_c_order():
    a = np.arange(24, dtype=np.int32).reshape(4, 6)[:, ::2].T
    np.testing.assert_array_equal(codec.from_tensor(codec.to_tensor(a)), a)


def test_out_tensor_is_overwritten_not_appended():
    t = codec.to_tensor(np.zeros((5, 5), np.float32))
    codec.to_tensor(np.ones(3, np.uint8), out=t)
    assert list(t.shape) == [3] and t.dtype == pb.DTYPE_UINT8 and t.data == b"\x01\x01\x01"


@pytest.mark.parametrize("dtype", ["c8", "U3", "O", "M8[ns]"])
def test_unsupported_dtype_is_a_payload_error(dtype):
    with pytest.raises(codec.PayloadError, match="unsupported dtype"):
        codec.to_tensor(np.zeros(2, dtype=dtype))


def test_wrong_dtype_is_a_payload_error():
    t = codec.to_tensor(np.zeros((2, 2), np.float32))
    with pytest.raises(codec.PayloadError, match="dtype"):
        codec.from_tensor(t, dtype=np.uint32)


@pytest.mark.parametrize("shape", [(2,), (2, 3), (3, 2), (2, 2, 1), (None, 3), (3, None)], ids=str)
def test_wrong_shape_is_a_payload_error(shape):
    t = codec.to_tensor(np.zeros((2, 2), np.float32))
    with pytest.raises(codec.PayloadError, match="shape"):
        codec.from_tensor(t, shape=shape)


def test_none_in_shape_matches_any_size():
    t = codec.to_tensor(np.zeros((2, 5), np.uint16))
    assert codec.from_tensor(t, shape=(None, 5)).shape == (2, 5)
    assert codec.from_tensor(t, shape=(None, None)).shape == (2, 5)


@pytest.mark.parametrize("delta", [-1, 1, -16])
def test_wrong_byte_size_is_a_payload_error(delta):
    t = codec.to_tensor(np.zeros((2, 2), np.float32))
    t.data = bytes(len(t.data) + delta)
    with pytest.raises(codec.PayloadError, match="bytes"):
        codec.from_tensor(t)


def test_unknown_or_unset_dtype_code_is_a_payload_error():
    with pytest.raises(codec.PayloadError, match="dtype code"):
        codec.from_tensor(Tensor())
    t = Tensor(shape=[1], data=b"\x00")
    t.dtype = 99  # open enum: unknown values survive parsing
    with pytest.raises(codec.PayloadError, match="dtype code 99"):
        codec.from_tensor(t)


def test_decode_is_a_read_only_view_without_a_further_copy():
    a = np.arange(1000, dtype=np.float32)
    back = codec.from_tensor(codec.decode(Frame, _frame(a)).input)
    assert not back.flags.writeable and not back.flags.owndata
    base = back
    while isinstance(base, np.ndarray):
        base = base.base
    assert isinstance(base, bytes) and len(base) == a.nbytes  # a view of the field's bytes
    with pytest.raises(ValueError):
        back[0] = 1.0


def _frame(a: np.ndarray) -> bytes:
    msg = Frame(header=Header(valid=True))
    codec.to_tensor(a, out=msg.input)
    return msg.SerializeToString()


@pytest.mark.parametrize(
    "payload",
    [b"\xff" * 16, b"\x0a\xff\xff\xff\xff\x0f", b"\x08", bytes(range(256)), b"\x0a\x05abc"],
    ids=["ff", "huge-length", "truncated-varint", "range", "short-submessage"],
)
def test_garbage_is_a_payload_error(payload):
    with pytest.raises(codec.PayloadError):
        codec.decode(LidarScan, payload)


@pytest.mark.parametrize("payload", [b"", LidarScan(sensor="front").SerializeToString()])
def test_message_without_header_is_a_payload_error(payload):
    with pytest.raises(codec.PayloadError, match="without a header"):
        codec.decode(LidarScan, payload)


@pytest.mark.parametrize("kind", [bytearray, memoryview])
def test_decode_accepts_buffer_types(kind):
    raw = _frame(np.ones(3, np.uint8))
    assert codec.decode(Frame, kind(raw)).header.valid


def test_empty_header_counts_as_present():
    msg = LidarScan(sensor="front")
    msg.header.SetInParent()
    assert codec.decode(LidarScan, msg.SerializeToString()).sensor == "front"


def test_is_empty():
    assert codec.is_empty(Tensor())
    assert not codec.is_empty(codec.to_tensor(np.zeros(0, np.uint8)))
    assert not codec.is_empty(codec.to_tensor(np.float32(1.0)))


@pytest.mark.parametrize(
    ("shape", "data"),
    [([65536] * 4, b""), ([0] + [2**32 - 1] * 3, b""), ([1] * 65, b"\x00"), ([0] * 65, b"")],
    ids=["product-wraps-int64", "empty-but-too-big", "65-dims", "empty-65-dims"],
)
def test_shapes_numpy_cannot_hold_are_payload_errors(shape, data):
    with pytest.raises(codec.PayloadError):
        codec.from_tensor(Tensor(dtype=pb.DTYPE_UINT8, shape=shape, data=data))
