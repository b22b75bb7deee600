"""Tensor <-> numpy, and message (de)serialisation with typed errors that callers count.

Two wire forms, told apart by their first bytes:

* plain protobuf: `encode(msg)`; Tensors carry their bytes in `data`. `to_tensor` fills one (one copy
  into protobuf), `from_tensor` reads it (protobuf copies a bytes field on every read).
* split payload, for the hot streams (scans, frames, segmentations): `split(msg, {"input": a, ...})`
  describes the named Tensor fields (dtype, shape, `in_tail`, `tail_offset`) and keeps the arrays
  beside the message; `encode` then joins message and arrays into one bytes object (the one copy of
  each array), the layout of proto/forksense/v1/forksense.proto. `decode` parses only the small
  message and returns a `Split` again, whose tail Tensors are `TensorView`s over the received bytes:
  `from_tensor` returns a read-only array over the payload with no copy at all.

A `Split` reads like its message (`s.header.seq`, `s.HasField(...)`), on both sides of the wire.

Everything a payload claims (lengths, offsets, dtype x shape) is checked before it is used; a bad
payload raises PayloadError, which callers count.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from google.protobuf.message import DecodeError, Message

from forksense.contracts.messages import Tensor, pb

TAIL_MAGIC = b"FKS1"  # 'F' would be protobuf field 8 with wire type 6, which does not exist
_PREFIX = struct.Struct("<4sI")  # magic, length of the serialised message
TAIL_ALIGN = 64  # the tail and each array in it start at a multiple of this (relative to the payload)
_ZEROS = bytes(TAIL_ALIGN)


class PayloadError(ValueError):
    """A message or Tensor that cannot be decoded or does not have the expected dtype/shape."""


_TO_NP: dict[int, np.dtype[Any]] = {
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


def _le(arr: np.ndarray) -> np.dtype:
    dtype = arr.dtype.newbyteorder("<") if arr.dtype.byteorder == ">" else arr.dtype
    if np.dtype(dtype) not in _FROM_NP:
        raise PayloadError(f"unsupported dtype {arr.dtype} for a Tensor")
    return np.dtype(dtype)


def to_tensor(array: np.ndarray, out: Tensor | None = None) -> Tensor:
    """Fill `out` (or a new Tensor) from an array of a supported dtype, bytes in `data` (plain form)."""
    arr = np.asarray(array)
    dtype = _le(arr)
    t = out if out is not None else Tensor()
    t.dtype = _FROM_NP[dtype]
    del t.shape[:]
    t.shape.extend(arr.shape)
    t.data = np.ascontiguousarray(arr, dtype=dtype).tobytes()
    t.in_tail, t.tail_offset = False, 0
    return t


@dataclass(frozen=True, slots=True)
class TensorView:
    """A Tensor whose bytes stayed in the received payload: what `Split` returns for tail fields."""

    dtype: int
    shape: tuple[int, ...]
    data: memoryview  # read-only, exactly dtype x shape bytes
    tail_offset: int
    in_tail: bool = True


class Split:
    """A message whose Tensor bytes travel in the payload's tail rather than in protobuf.

    Attribute access goes to the protobuf message (`split.header.seq`, `split.HasField(...)`), except
    for the tail's Tensor fields: those come back as `TensorView`s, which `from_tensor` and `is_empty`
    take like Tensors. `message` is the protobuf message itself (its tail Tensors have empty `data`);
    `message_of` unwraps either form. Made by `split` (to send) and by `decode` (received).
    """

    __slots__ = ("message", "tail")

    def __init__(self, message: Message, tail: dict[str, TensorView]) -> None:
        self.message, self.tail = message, tail

    def __getattr__(self, name: str) -> Any:
        view = self.tail.get(name)
        return view if view is not None else getattr(self.message, name)

    def __repr__(self) -> str:
        return f"Split({type(self.message).__name__}, tail={sorted(self.tail)})"


def message_of(msg: Message | Split) -> Message:
    return msg.message if isinstance(msg, Split) else msg


def split(msg: Message, arrays: Mapping[str, np.ndarray]) -> Split:
    """`msg` with `arrays` (Tensor field name -> array) to travel in the payload's tail.

    The named Tensor fields of `msg` are set to describe their arrays (dtype, shape, tail offset, no
    data). The arrays are not copied here (only made contiguous little-endian where they are not):
    they must not change until the message is encoded.
    """
    fields = _tensor_fields(type(msg))  # type: ignore[arg-type]  # (HASHABLE_TYPE)
    tail: dict[str, TensorView] = {}
    offset = 0
    for field, array in arrays.items():
        if field not in fields:
            raise ValueError(f"{type(msg).__name__} has no Tensor field {field!r}")
        arr = np.asarray(array)
        dtype = _le(arr)
        arr = np.ascontiguousarray(arr, dtype=dtype).reshape(arr.shape)  # (it makes a 0-d array 1-d)
        t = getattr(msg, field)
        t.dtype = _FROM_NP[dtype]
        del t.shape[:]
        t.shape.extend(arr.shape)
        t.data, t.in_tail, t.tail_offset = b"", True, offset
        data = memoryview(arr.reshape(-1).view(np.uint8))  # type: ignore[arg-type]  # (NDARRAY_BUFFER)
        tail[field] = TensorView(t.dtype, arr.shape, data, offset)
        offset = _aligned(offset + arr.nbytes)
    return Split(msg, tail)


def from_tensor(
    t: Tensor | TensorView,
    dtype: np.dtype | type | str | None = None,
    shape: tuple[int | None, ...] | None = None,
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
    if t.in_tail and not isinstance(t, TensorView):
        raise PayloadError("Tensor's bytes are in the payload tail: read it from the Split message")
    if len(data) != expected:
        raise PayloadError(f"Tensor of shape {dims} {np_dtype} needs {expected} bytes, has {len(data)}")
    try:
        return np.frombuffer(data, dtype=np_dtype).reshape(dims)
    except ValueError as exc:  # numpy's own limits (more than 64 dims, an empty array too big to index)
        raise PayloadError(f"Tensor of shape {dims[:8]}... cannot be an array: {exc}") from None


def is_empty(t: Tensor | TensorView) -> bool:
    return len(t.shape) == 0 and len(t.data) == 0


# HASHABLE_TYPE: a class is hashable, but protobuf's stubs declare Message unhashable, which mypy carries
# over to type[Message] at the cached call. NDARRAY_BUFFER: an ndarray is a buffer; numpy's stubs say so
# only from Python 3.12 on.
@cache
def _tensor_fields(message_type: type[Message]) -> tuple[str, ...]:
    return tuple(
        f.name
        for f in message_type.DESCRIPTOR.fields
        if f.message_type is not None and f.message_type.full_name == "forksense.v1.Tensor"
    )


def _parse(message_type: type[Message], head: bytes | memoryview) -> Message:
    msg = message_type()
    try:
        msg.ParseFromString(head)  # type: ignore[arg-type]  # protobuf parses any buffer, memoryview too
    except (DecodeError, RuntimeError, ValueError, TypeError) as exc:
        raise PayloadError(f"cannot decode {message_type.DESCRIPTOR.name}: {exc}") from None
    if not msg.HasField("header"):
        raise PayloadError(f"{message_type.DESCRIPTOR.name} without a header")
    return msg


def decode(message_type: type[Message], payload: bytes | bytearray | memoryview) -> Message | Split:
    """The message of a plain or split payload (a `Split` when its Tensors are in the tail)."""
    if not isinstance(payload, bytes):
        payload = bytes(payload)  # the views of a Split must not see a buffer that changes
    if not payload.startswith(TAIL_MAGIC):
        msg = _parse(message_type, payload)
        for name in _tensor_fields(message_type):  # type: ignore[arg-type]  # (HASHABLE_TYPE)
            if getattr(msg, name).in_tail:
                raise PayloadError(f"{name} claims a payload tail that a plain message does not have")
        return msg
    name = message_type.DESCRIPTOR.name
    if len(payload) < _PREFIX.size:
        raise PayloadError(f"split {name} payload of {len(payload)} bytes is shorter than its prefix")
    _, n = _PREFIX.unpack_from(payload)
    if n > len(payload) - _PREFIX.size:
        raise PayloadError(f"split {name} payload claims a {n}-byte message in {len(payload)} bytes")
    view = memoryview(payload)
    msg = _parse(message_type, view[_PREFIX.size : _PREFIX.size + n])
    tail_start = _aligned(_PREFIX.size + n)
    tail: dict[str, TensorView] = {}
    for field in _tensor_fields(message_type):  # type: ignore[arg-type]  # (HASHABLE_TYPE)
        t = getattr(msg, field)
        if not t.in_tail:
            continue
        np_dtype = _TO_NP.get(t.dtype)
        if np_dtype is None:
            raise PayloadError(f"{name}.{field} has unknown dtype code {t.dtype}")
        if t.data:
            raise PayloadError(f"{name}.{field} has bytes both in data and in the tail")
        dims = tuple(int(d) for d in t.shape)
        size = math.prod(dims) * np_dtype.itemsize  # Python ints: no wrap-around
        start = tail_start + t.tail_offset
        if start + size > len(payload):
            raise PayloadError(
                f"{name}.{field}: {size} bytes at tail offset {t.tail_offset} run past the "
                f"{len(payload)}-byte payload"
            )
        tail[field] = TensorView(t.dtype, dims, view[start : start + size], t.tail_offset)
    return Split(msg, tail) if tail else msg


def _aligned(n: int) -> int:
    return n + (-n) % TAIL_ALIGN


def encode(msg: Message | Split) -> bytes:
    """Plain protobuf for a message; the split payload for a `Split` (one copy of its arrays)."""
    if not isinstance(msg, Split):
        return msg.SerializeToString()
    head = msg.message.SerializeToString()
    parts: list[bytes | memoryview] = [_PREFIX.pack(TAIL_MAGIC, len(head)), head]
    end = _PREFIX.size + len(head)
    tail_start = _aligned(end)
    for view in sorted(msg.tail.values(), key=lambda v: v.tail_offset):
        start = tail_start + view.tail_offset
        parts.append(_ZEROS[: start - end])
        parts.append(view.data)
        end = start + len(view.data)
    return b"".join(parts)
