"""Tensor <-> numpy, and message (de)serialisation with typed errors that callers count.

A Tensor is a C-contiguous little-endian array. Encoding costs one copy (protobuf needs bytes);
decoding returns a read-only view over one copy of the field's bytes (protobuf copies a bytes
field when it is read).
"""

from __future__ import annotations

import math

import numpy as np
from google.protobuf.message import DecodeError, Message

from services.common.messages import Tensor, pb


class PayloadError(ValueError):
    """A message or Tensor that cannot be decoded or does not have the expected dtype/shape."""


_TO_NP = {
    pb.DTYPE_UINT8: np.dtype("<u1"),
    pb.DTYPE_UINT16: np.dtype("<u2"),
    pb.DTYPE_UINT32: np.dtype("<u4"),
    pb.DTYPE_UINT64: np.dtype("<u8"),
    pb.DTYPE_INT8: np.dtype("<i1"),
    pb.DTYPE_INT16: np.dtype("<i2"),
    pb.DTYPE_INT32: np.dtype("<i4"),
    pb.DTYPE_INT64: np.dtype("<i8"),
    pb.DTYPE_FLOAT16: np.dtype("<f2"),
    pb.DTYPE_FLOAT32: np.dtype("<f4"),
    pb.DTYPE_FLOAT64: np.dtype("<f8"),
    pb.DTYPE_BOOL: np.dtype("?"),
}
_FROM_NP = {v: k for k, v in _TO_NP.items()}


def to_tensor(array: np.ndarray, out: Tensor | None = None) -> Tensor:
    """Fill `out` (or a new Tensor) from an array of a supported dtype."""
    arr = np.asarray(array)
    dtype = arr.dtype.newbyteorder("<") if arr.dtype.byteorder == ">" else arr.dtype
    code = _FROM_NP.get(np.dtype(dtype))
    if code is None:
        raise PayloadError(f"unsupported dtype {arr.dtype} for a Tensor")
    t = out if out is not None else Tensor()
    t.dtype = code
    del t.shape[:]
    t.shape.extend(arr.shape)
    t.data = np.ascontiguousarray(arr, dtype=dtype).tobytes()
    return t


def from_tensor(
    t: Tensor, dtype: np.dtype | type | str | None = None, shape: tuple[int | None, ...] | None = None
) -> np.ndarray:
    """A read-only view of the Tensor's bytes; checks dtype, shape (None = any size) and byte size."""
    np_dtype = _TO_NP.get(t.dtype)
    if np_dtype is None:
        raise PayloadError(f"Tensor has unknown dtype code {t.dtype}")
    if dtype is not None and np.dtype(dtype) != np_dtype:
        raise PayloadError(f"Tensor dtype {np_dtype} where {np.dtype(dtype)} was expected")
    dims = tuple(int(d) for d in t.shape)
    if shape is not None and (
        len(shape) != len(dims) or any(w is not None and w != d for w, d in zip(shape, dims, strict=True))
    ):
        raise PayloadError(f"Tensor shape {dims} where {shape} was expected")
    expected = math.prod(dims) * np_dtype.itemsize  # Python ints: a crafted shape cannot wrap to 0
    data = t.data  # each access to a protobuf bytes field copies it: read it once
    if len(data) != expected:
        raise PayloadError(f"Tensor of shape {dims} {np_dtype} needs {expected} bytes, has {len(data)}")
    try:
        return np.frombuffer(data, dtype=np_dtype).reshape(dims)
    except ValueError as exc:  # numpy's own limits (more than 64 dims, an empty array too big to index)
        raise PayloadError(f"Tensor of shape {dims[:8]}... cannot be an array: {exc}") from None


def is_empty(t: Tensor) -> bool:
    return len(t.shape) == 0 and len(t.data) == 0


def decode(message_type: type[Message], payload: bytes | bytearray | memoryview) -> Message:
    msg = message_type()
    try:
        msg.ParseFromString(bytes(payload) if not isinstance(payload, bytes) else payload)
    except (DecodeError, RuntimeError, ValueError) as exc:
        raise PayloadError(f"cannot decode {message_type.DESCRIPTOR.name}: {exc}") from None
    if not msg.HasField("header"):
        raise PayloadError(f"{message_type.DESCRIPTOR.name} without a header")
    return msg


def encode(msg: Message) -> bytes:
    return msg.SerializeToString()
