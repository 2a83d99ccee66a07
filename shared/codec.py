"""The one wire format: msgpack of a message, arrays as raw bytes.

A payload is a msgpack array `[type_name, schema_version, fields]`, where `fields` is the
message's fields as a msgpack map. A numpy array is a msgpack extension (code 1) holding a
2-byte little-endian header length, a msgpack header `[dtype.str, shape]` and the array's
C-ordered bytes; decoding wraps those bytes with `np.frombuffer`: no per-element work either
way, so a 1.2 MB point cloud costs a memory copy, not a Python loop.

Decoding checks, in order: the payload size against the limit, that it is msgpack, that the
type is known, that the version is one this build understands, and that the fields validate.
Each failure is its own `CodecError` subclass so a subscriber can count them apart.
"""

from __future__ import annotations

import struct
from enum import Enum
from typing import Any, TypeVar

import msgpack
import numpy as np
from pydantic import BaseModel, ValidationError

from shared.messages import Message

DEFAULT_MAX_PAYLOAD = 16 * 1024 * 1024
_ARRAY_EXT = 1
_HEADER_LEN = struct.Struct("<H")

M = TypeVar("M", bound=Message)


class CodecError(ValueError):
    """A payload that cannot become a message."""


class PayloadTooLarge(CodecError):
    pass


class MalformedPayload(CodecError):
    pass


class UnknownMessageType(CodecError):
    pass


class UnknownSchemaVersion(CodecError):
    pass


class UnexpectedMessageType(CodecError):
    pass


class EncodeError(CodecError):
    """A message holding a value msgpack cannot carry (an int over 64 bits, a lone surrogate)."""


def _pack_array(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise TypeError("object arrays cannot be encoded")
        array = np.ascontiguousarray(obj)
        header = msgpack.packb([array.dtype.str, list(array.shape)])
        return msgpack.ExtType(_ARRAY_EXT, _HEADER_LEN.pack(len(header)) + header + array.tobytes())
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _unpack_ext(code: int, data: bytes) -> Any:
    if code != _ARRAY_EXT:
        raise MalformedPayload(f"unknown msgpack extension {code}")
    view = memoryview(data)
    (header_len,) = _HEADER_LEN.unpack_from(view)
    dtype_str, shape = msgpack.unpackb(view[2 : 2 + header_len])
    dtype = np.dtype(dtype_str)
    if dtype.hasobject:
        raise MalformedPayload("object arrays are not accepted")
    body = view[2 + header_len :]
    count = int(np.prod(shape, dtype=np.int64)) if shape else 1
    if count * dtype.itemsize != len(body):
        raise MalformedPayload(f"array body is {len(body)} bytes, header says {shape} of {dtype}")
    return np.frombuffer(body, dtype=dtype).reshape(shape)


def encode(message: Message) -> bytes:
    """Message → payload bytes."""
    if not isinstance(message, Message):
        raise TypeError(f"only Message subclasses travel on the bus, not {type(message).__name__}")
    # model_dump runs in pydantic's compiled core (10x a Python walk); arrays stay numpy until
    # the packer's hook, and str-valued enums pack as their strings
    body = [type(message).type_name(), type(message).SCHEMA_VERSION, message.model_dump()]
    try:
        return msgpack.packb(body, default=_pack_array, use_bin_type=True)
    except (OverflowError, UnicodeEncodeError, TypeError, ValueError) as exc:
        raise EncodeError(f"cannot encode {type(message).type_name()}: {exc}") from None


def decode_envelope(payload: bytes | bytearray | memoryview, max_size: int = DEFAULT_MAX_PAYLOAD) -> tuple[str, int, dict]:
    """Payload → (type name, schema version, raw fields), without validating the fields."""
    if len(payload) > max_size:
        raise PayloadTooLarge(f"payload of {len(payload)} bytes exceeds the limit of {max_size}")
    try:
        envelope = msgpack.unpackb(payload, ext_hook=_unpack_ext, raw=False, strict_map_key=False)
    except CodecError:
        raise
    except Exception as exc:  # msgpack raises several unrelated types for garbage
        raise MalformedPayload(f"not msgpack: {exc}") from None
    if (
        not isinstance(envelope, list)
        or len(envelope) != 3
        or not isinstance(envelope[0], str)
        or not isinstance(envelope[1], int)
        or not isinstance(envelope[2], dict)
    ):
        raise MalformedPayload("not a [type, version, fields] envelope")
    return envelope[0], envelope[1], envelope[2]


def decode(
    payload: bytes | bytearray | memoryview,
    expected: type[M] | None = None,
    max_size: int = DEFAULT_MAX_PAYLOAD,
) -> M | Message:
    """Payload → message. With `expected`, any other message type is an error."""
    type_name, version, fields = decode_envelope(payload, max_size)
    cls = Message.registry.get(type_name)
    if cls is None:
        raise UnknownMessageType(f"unknown message type {type_name!r}")
    if expected is not None and cls is not expected:
        raise UnexpectedMessageType(f"expected {expected.type_name()}, got {type_name}")
    if version != cls.SCHEMA_VERSION:
        raise UnknownSchemaVersion(
            f"{type_name} schema version {version}; this build reads version {cls.SCHEMA_VERSION}"
        )
    try:
        return cls.model_validate(fields)
    except ValidationError as exc:
        raise MalformedPayload(f"{type_name} fields invalid: {exc.error_count()} error(s): {exc.errors()[0]['msg']}") from None


def summarize(value: Any) -> Any:
    """A message (or field) as JSON-ready data, arrays replaced by shape/dtype/min/max."""
    if isinstance(value, np.ndarray):
        out: dict[str, Any] = {"shape": list(value.shape), "dtype": value.dtype.str}
        if value.size and value.dtype.kind in "biuf":
            out["min"] = _plain(value.min())
            out["max"] = _plain(value.max())
        return {"array": out}
    if isinstance(value, BaseModel):
        return {name: summarize(getattr(value, name)) for name in type(value).model_fields}
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, dict):
        return {str(k): summarize(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [summarize(v) for v in value]
    if isinstance(value, bytes):
        return {"bytes": len(value)}
    return _plain(value)


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and value != value:  # NaN is not JSON
        return None
    return value
