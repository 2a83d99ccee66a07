"""The one wire format: a msgpack envelope, then the arrays' raw bytes.

    payload = b"CNV1" | u32 envelope length (little-endian) | envelope | array bodies

The envelope is msgpack `[type_name, schema_version, fields]`, `fields` the message's fields as
a map. A numpy array inside it is a msgpack extension (code 1) holding only
`[dtype.str, shape, offset, nbytes]`; its C-ordered bytes follow the envelope at `offset`.
Encoding joins the envelope and the array buffers in one copy; decoding wraps the bytes with
`np.frombuffer` (no copy: the array is a read-only view into the payload). So a 1.2 MB point
cloud costs one memory copy out and none in, and never a per-element loop.

Decoding checks, in order: the payload size against the limit, the framing, that the envelope
is msgpack, that the type is known, that the schema version is one this build reads, that every
number in it is finite (a NaN or an infinity from another process is never a measurement; the
arrays too), and that the fields validate. Each failure is its own `CodecError` subclass so a
subscriber can count them apart. (The bus checks one more thing, the stamp against the
receiver's clock: `shared.bus`.)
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
MAGIC = b"CNV1"
_PREFIX = struct.Struct("<4sI")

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


class NotFinite(CodecError):
    """A NaN or an infinity in a message from the bus."""


def check_finite(value: Any, where: str = "") -> None:
    """Raise `NotFinite` naming the first field that holds a NaN or an infinity (in a float, or
    in a float array: one vectorised test per array, so a point cloud costs a fraction of a ms)."""
    if isinstance(value, float):
        if value != value or value in (float("inf"), float("-inf")):
            raise NotFinite(f"{where or 'a field'} is {value}")
    elif isinstance(value, dict):
        for k, v in value.items():
            if isinstance(v, float | dict | list | np.ndarray):
                check_finite(v, f"{where}.{k}" if where else str(k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            if isinstance(v, float | dict | list | np.ndarray):
                check_finite(v, f"{where}[{i}]")
    elif isinstance(value, np.ndarray) and value.dtype.kind in "fc" and value.size and not np.isfinite(value).all():
        raise NotFinite(f"{where or 'an array'} holds NaN or infinity")


class EncodeError(CodecError):
    """A message holding a value msgpack cannot carry (an int over 64 bits, a lone surrogate)."""


def encode(message: Message) -> bytes:
    """Message → payload bytes."""
    if not isinstance(message, Message):
        raise TypeError(f"only Message subclasses travel on the bus, not {type(message).__name__}")
    bodies: list[np.ndarray] = []
    offset = 0

    def pack_array(obj: Any) -> Any:
        nonlocal offset
        if isinstance(obj, np.ndarray):
            if obj.dtype.hasobject:
                raise TypeError("object arrays cannot be encoded")
            array = np.ascontiguousarray(obj)
            header = msgpack.packb([array.dtype.str, list(array.shape), offset, array.nbytes])
            bodies.append(array)
            offset += array.nbytes
            return msgpack.ExtType(_ARRAY_EXT, header)
        if isinstance(obj, np.generic):
            return obj.item()
        raise TypeError(f"cannot encode {type(obj).__name__}")

    # model_dump runs in pydantic's compiled core (10x a Python walk); arrays stay numpy until
    # the packer's hook, and str-valued enums pack as their strings
    body = [type(message).type_name(), type(message).SCHEMA_VERSION, message.model_dump()]
    try:
        envelope = msgpack.packb(body, default=pack_array, use_bin_type=True)
    except (OverflowError, UnicodeEncodeError, TypeError, ValueError) as exc:
        raise EncodeError(f"cannot encode {type(message).type_name()}: {exc}") from None
    prefix = _PREFIX.pack(MAGIC, len(envelope))
    return b"".join([prefix, envelope, *bodies]) if bodies else prefix + envelope


def frame(envelope: bytes, bodies: bytes = b"") -> bytes:
    """Frame an already-packed envelope (for tools and tests that build payloads by hand)."""
    return _PREFIX.pack(MAGIC, len(envelope)) + envelope + bodies


_DTYPES: dict[str, np.dtype] = {}


def _dtype(name: str) -> np.dtype:
    dtype = _DTYPES.get(name)
    if dtype is None:
        dtype = np.dtype(name)
        if dtype.hasobject:
            raise MalformedPayload("object arrays are not accepted")
        if len(_DTYPES) < 256:  # names come from the wire: keep the cache bounded
            _DTYPES[name] = dtype
    return dtype


def _array_hook(payload: bytes | bytearray | memoryview, bodies_start: int) -> Any:
    """The msgpack ext hook: array headers → views into the payload's body section."""
    payload_len = len(payload)

    def hook(code: int, data: bytes) -> Any:
        if code != _ARRAY_EXT:
            raise MalformedPayload(f"unknown msgpack extension {code}")
        try:
            dtype_str, shape, offset, nbytes = msgpack.unpackb(data)
            dtype = _dtype(dtype_str)
            shape = tuple(shape)
            count = 1
            for d in shape:
                if type(d) is not int or d < 0:
                    raise ValueError
                count *= d
        except CodecError:
            raise
        except Exception:
            raise MalformedPayload("bad array header") from None
        start = bodies_start + offset
        if type(offset) is not int or offset < 0 or count * dtype.itemsize != nbytes or start + nbytes > payload_len:
            raise MalformedPayload(f"array body of {nbytes} B at {offset} does not fit {shape} of {dtype}")
        if count == 0:
            array = np.empty(shape, dtype)
            array.flags.writeable = False
            return array
        # a read-only view: no copy, the payload stays alive as long as the array does
        return np.ndarray(shape, dtype, buffer=payload, offset=start)

    return hook


def decode_envelope(payload: bytes | bytearray | memoryview, max_size: int = DEFAULT_MAX_PAYLOAD) -> tuple[str, int, dict]:
    """Payload → (type name, schema version, raw fields), without validating the fields."""
    if len(payload) > max_size:
        raise PayloadTooLarge(f"payload of {len(payload)} bytes exceeds the limit of {max_size}")
    if len(payload) < _PREFIX.size or bytes(payload[:4]) != MAGIC:
        raise MalformedPayload("not a CausalNav payload (bad framing)")
    _, envelope_len = _PREFIX.unpack_from(payload)
    bodies_start = _PREFIX.size + envelope_len
    if bodies_start > len(payload):
        raise MalformedPayload(f"envelope of {envelope_len} B overruns a {len(payload)} B payload")
    try:
        envelope = msgpack.unpackb(
            memoryview(payload)[_PREFIX.size : bodies_start],
            ext_hook=_array_hook(payload, bodies_start),
            raw=False,
            strict_map_key=False,
        )
    except CodecError:
        raise
    except Exception as exc:  # msgpack raises several unrelated types for garbage
        raise MalformedPayload(f"envelope is not msgpack: {exc}") from None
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
    check_finite(fields)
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
