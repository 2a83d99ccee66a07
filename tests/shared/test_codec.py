"""The codec round-trips every message type, arrays included, and rejects bad payloads by type."""

from __future__ import annotations

import enum
import types
import typing

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from pydantic import BaseModel

from shared.codec import (
    EncodeError,
    MalformedPayload,
    PayloadTooLarge,
    UnexpectedMessageType,
    UnknownMessageType,
    UnknownSchemaVersion,
    decode,
    decode_envelope,
    encode,
    frame,
    summarize,
)
from shared.messages import ArraySpec, Detection2D, Detections2D, Message, PointCloud, Text

INT64 = st.integers(min_value=-(2**63), max_value=2**63 - 1)
TEXT = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=12)
# every number on the bus is finite: a NaN or an infinity is refused (test below)
FLOAT = st.floats(allow_nan=False, allow_infinity=False)


def array_strategy(spec: ArraySpec) -> st.SearchStrategy[np.ndarray]:
    dtype = np.dtype(spec.dtype or "float64")
    if spec.shape is None:
        shape = hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4)
    else:
        shape = st.tuples(*[st.just(d) if d is not None else st.integers(0, 6) for d in spec.shape])
    elements = {"allow_nan": False, "allow_infinity": False} if dtype.kind in "fc" else None
    return hnp.arrays(dtype, shape, elements=elements)


def strategy_for(annotation: typing.Any) -> st.SearchStrategy[typing.Any]:
    """A Hypothesis strategy for a field annotation of the message schemas."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Annotated:
        spec = next((a for a in annotation.__metadata__ if isinstance(a, ArraySpec)), None)
        return array_strategy(spec) if spec else strategy_for(args[0])
    if origin in (typing.Union, types.UnionType):
        return st.one_of(*[strategy_for(a) for a in args])
    if origin is list:
        return st.lists(strategy_for(args[0]), max_size=3)
    if origin is dict:
        return st.dictionaries(TEXT, strategy_for(args[1]), max_size=3)
    if origin is tuple:
        return st.tuples(*[strategy_for(a) for a in args])
    if annotation is type(None):
        return st.none()
    if isinstance(annotation, type):
        if issubclass(annotation, enum.Enum):
            return st.sampled_from(list(annotation))
        if issubclass(annotation, BaseModel):
            return model_strategy(annotation)
        if annotation is bool:
            return st.booleans()
        if annotation is int:
            return INT64
        if annotation is float:
            return FLOAT
        if annotation is str:
            return TEXT
    raise NotImplementedError(f"no strategy for {annotation!r}")


def model_strategy(cls: type[BaseModel]) -> st.SearchStrategy[BaseModel]:
    hints = typing.get_type_hints(cls, include_extras=True)
    fields = {name: strategy_for(hints[name]) for name in cls.model_fields}
    return st.fixed_dictionaries(fields).map(lambda values: cls(**values))


def same(a: typing.Any, b: typing.Any) -> bool:
    """Structural equality that treats arrays by dtype, shape and bytes (NaN == NaN)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and a.tobytes() == b.tobytes()
        )
    if isinstance(a, BaseModel):
        return type(a) is type(b) and all(same(getattr(a, f), getattr(b, f)) for f in type(a).model_fields)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and a != a:
        return b != b
    return type(a) is type(b) and a == b


ALL_TYPES = sorted(Message.registry.values(), key=lambda c: c.__name__)


def test_every_message_type_is_covered():
    # the schemas the key space needs; a new one must be added here and gets tested below
    names = {c.__name__ for c in ALL_TYPES}
    assert {
        "PointCloud", "CameraInfo", "Detections2D", "GnssFix", "Imu", "WheelOdometry", "EgoState",
        "ObjectObservations", "MoverTracks", "GraphDelta", "GraphSnapshot", "NavGoal", "NavStatus",
        "GlobalPlan", "LocalTrajectory", "ControlCommand", "EmergencyStop", "ControlStatus", "ClockTick", "Health",
    } <= names


@pytest.mark.parametrize("message_type", ALL_TYPES, ids=lambda c: c.__name__)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=st.data())
def test_round_trip(message_type, data):
    message = data.draw(model_strategy(message_type))
    payload = encode(message)
    back = decode(payload, message_type)
    assert same(message, back)
    assert same(decode(payload), back)  # decoding without the expected type finds it by name


def test_arrays_travel_as_raw_bytes_and_come_back_as_views():
    points = np.arange(300_000, dtype=np.float32).reshape(100_000, 3)
    payload = encode(PointCloud(stamp=1.5, points=points))
    # raw bytes + a small header, not one msgpack element per float
    assert points.nbytes < len(payload) < points.nbytes + 200
    assert payload.endswith(points.tobytes())
    back = decode(payload, PointCloud)
    assert back.points.dtype == np.float32 and back.points.shape == (100_000, 3)
    assert np.array_equal(back.points, points)
    assert not back.points.flags.writeable  # a view into the payload


def test_non_contiguous_and_big_endian_arrays_round_trip():
    base = np.arange(24, dtype=">f4").reshape(4, 6)
    cloud = PointCloud(points=base[:, ::2].astype(np.float32))
    assert np.array_equal(decode(encode(cloud), PointCloud).points, base[:, ::2])
    mask = np.zeros((3, 5), bool)
    mask[1, 2:] = True
    dets = Detections2D(width=5, height=3, detections=[Detection2D(label="bench", score=0.9, box=(0, 0, 4, 2), mask=mask)])
    assert np.array_equal(decode(encode(dets), Detections2D).detections[0].mask, mask)


def test_oversized_payload_is_a_typed_error():
    payload = encode(Text(text="x" * 2000))
    with pytest.raises(PayloadTooLarge):
        decode(payload, max_size=1000)
    assert decode(payload, max_size=len(payload)).text == "x" * 2000


def test_unknown_schema_version_is_a_typed_error():
    name, version, fields = decode_envelope(encode(Text(text="hi")))
    with pytest.raises(UnknownSchemaVersion, match="version 2"):
        decode(frame(msgpack.packb([name, version + 1, fields])))


@pytest.mark.parametrize(
    "payload, error",
    [
        (b"", MalformedPayload),
        (b"\xc1garbage", MalformedPayload),
        (frame(b"\xc1"), MalformedPayload),
        (frame(msgpack.packb({"not": "an envelope"})), MalformedPayload),
        (frame(msgpack.packb(["Nope", 1, {}])), UnknownMessageType),
        (frame(msgpack.packb(["Text", 1, {"text": 5}])), MalformedPayload),
        (frame(msgpack.packb(["Text", 1, {"text": "a", "surprise": 1}])), MalformedPayload),
        (frame(msgpack.packb(["PointCloud", 1, {"points": msgpack.ExtType(1, b"junk")}])), MalformedPayload),
        (frame(msgpack.packb(["PointCloud", 1, {"points": msgpack.ExtType(7, b"")}])), MalformedPayload),
        (frame(msgpack.packb(["PointCloud", 1, {"points": msgpack.ExtType(1, msgpack.packb(["<f4", [2, 3], 0, 24]))}]), b"\0" * 23), MalformedPayload),
        (frame(msgpack.packb(["PointCloud", 1, {"points": msgpack.ExtType(1, msgpack.packb(["|O", [1], 0, 8]))}]), b"\0" * 8), MalformedPayload),
        (frame(msgpack.packb(["PointCloud", 1, {"points": msgpack.ExtType(1, msgpack.packb(["<f4", [-1, 3], 0, 0]))}])), MalformedPayload),
        (encode(Text(text="hi"))[:-1], MalformedPayload),  # the envelope overruns the payload
    ],
)
def test_malformed_payloads_are_typed_errors(payload, error):
    with pytest.raises(error):
        decode(payload)


def test_array_with_a_lying_header_is_rejected():
    good = encode(PointCloud(points=np.zeros((4, 3), np.float32)))
    with pytest.raises(MalformedPayload):
        decode(good[:-4])  # truncated array body


def test_decode_rejects_a_different_type_when_one_is_expected():
    with pytest.raises(UnexpectedMessageType):
        decode(encode(Text(text="hi")), PointCloud)


def test_validation_applies_array_shapes():
    with pytest.raises(ValueError):
        PointCloud(points=np.zeros((4, 2), np.float32))


def test_unencodable_values_raise_a_typed_error():
    with pytest.raises(EncodeError):
        encode(Text(text="\udc80"))
    with pytest.raises(TypeError):
        encode({"not": "a message"})


def test_summarize_replaces_arrays_with_their_shape():
    out = summarize(PointCloud(stamp=2.0, points=np.array([[1, 2, 3], [4, 5, 6]], np.float32)))
    assert out["points"] == {"array": {"shape": [2, 3], "dtype": "<f4", "min": 1.0, "max": 6.0}}
    assert out["stamp"] == 2.0


def test_a_tracks_history_travels_as_one_array_and_gives_its_boxes_back():
    from shared.messages import Box3D, MoverTrack, MoverTracks, StampedBox, Vec3

    boxes = [StampedBox(stamp=0.1 * k, box=Box3D(center=Vec3(x=k, y=2.0 * k, z=0.8), size=Vec3(x=0.6, y=0.5, z=1.7),
                                                 yaw=0.1 * k)) for k in range(5)]
    track = MoverTrack(track_id=7, box=boxes[-1].box, history=boxes)  # StampedBoxes, as a producer keeps them
    assert track.history.shape == (5, 8) and track.history.dtype == np.float64
    back = decode(encode(MoverTracks(stamp=0.4, tracks=[track])), MoverTracks).tracks[0]
    assert isinstance(back.history, np.ndarray) and not back.history.flags.writeable  # a view into the payload
    assert back.boxes() == boxes
    assert back.boxes(after=0.25) == boxes[3:]
    assert MoverTrack.model_validate_json(track.model_dump_json()).boxes() == boxes  # rows in JSON
    assert MoverTrack(track_id=1, box=Box3D()).history.shape == (0, 8)
    with pytest.raises(ValueError, match="shape"):
        MoverTrack(track_id=1, box=Box3D(), history=np.zeros((3, 7)))


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_a_nan_or_an_infinity_is_refused_in_a_field_or_an_array(bad):
    from shared.codec import NotFinite
    from shared.messages import EgoState, Pose

    ego = encode(EgoState(stamp=1.0, pose=Pose(x=bad)))
    with pytest.raises(NotFinite, match="pose.x"):
        decode(ego, EgoState)
    points = np.zeros((100, 3), np.float32)
    points[57, 2] = bad
    with pytest.raises(NotFinite, match="points"):
        decode(encode(PointCloud(stamp=1.0, points=points)), PointCloud)
    with pytest.raises(NotFinite):
        decode(encode(EgoState(stamp=bad)), EgoState)
    assert decode(encode(PointCloud(stamp=1.0, points=np.zeros((100, 3), np.float32))), PointCloud).stamp == 1.0
