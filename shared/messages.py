"""Every message that travels on the bus, in one place.

Conventions shared by all messages:

* `stamp` is seconds in the time base of `shared.clock` (simulator time in simulation, Unix
  time on a robot). It is the time the data describes (the sensor's capture time), not the
  time the message was sent.
* `frame` names the coordinate frame of any position in the message: `map` is the local ENU
  frame of the offline map (x east, y north, z up, metres, origin documented by the map
  loader), `base_link` is the robot body, `lidar` and `camera` the sensors.
* Angles are radians, yaw counter-clockwise from east (ENU x).
* Numpy arrays are fields of type `Array(...)`: they travel as raw bytes + dtype + shape and
  come back from the codec as read-only views into the received payload (no copy). Call
  `.copy()` before writing into one.
* Every message class has a `SCHEMA_VERSION`; bump it when a field changes meaning or type,
  and the codec will refuse payloads of a version it does not know instead of misreading them.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Annotated, Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PlainSerializer, PlainValidator, WithJsonSchema

# --------------------------------------------------------------------------------------------
# Arrays


@dataclass(frozen=True)
class ArraySpec:
    """What an `Array(...)` field accepts; kept in the annotation so tools can read it."""

    dtype: str | None
    shape: tuple[int | None, ...] | None


def Array(dtype: str | None = None, shape: tuple[int | None, ...] | None = None) -> Any:
    """A numpy array field, optionally with a dtype and a shape (None = any length)."""
    return Annotated[
        np.ndarray,
        ArraySpec(dtype, shape),
        PlainValidator(array_validator(dtype, shape)),
        PlainSerializer(lambda a: a.tolist(), when_used="json"),
        WithJsonSchema({"type": "array", "description": f"array dtype={dtype} shape={shape}"}),
    ]


def array_validator(dtype: str | None = None, shape: tuple[int | None, ...] | None = None) -> Any:
    """The check of an `Array(dtype, shape)` field: a value to an array of that dtype and shape."""
    np_dtype = np.dtype(dtype) if dtype is not None else None

    def validate(value: Any) -> np.ndarray:
        if type(value) is np.ndarray and (np_dtype is None or value.dtype == np_dtype):
            array = value  # the common case (and every decoded payload): no conversion
        else:
            if np_dtype is not None and isinstance(value, np.ndarray):
                if not np.can_cast(value.dtype, np_dtype, casting="same_kind"):
                    raise ValueError(f"array of dtype {value.dtype} cannot be {np_dtype}")
            array = np.asarray(value, dtype=np_dtype)
        if array.dtype.hasobject:
            raise ValueError("object arrays cannot travel on the bus")
        if shape is not None:
            if array.ndim != len(shape) or any(
                want is not None and got != want for got, want in zip(array.shape, shape, strict=True)
            ):
                raise ValueError(f"array of shape {array.shape}, expected {shape}")
        return array

    return validate


# --------------------------------------------------------------------------------------------
# Base


class Message(BaseModel):
    """Base of every bus message. Subclasses are registered by name for the codec."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)

    SCHEMA_VERSION: ClassVar[int] = 1
    registry: ClassVar[dict[str, type[Message]]] = {}

    stamp: float = 0.0

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.__name__ in Message.registry:
            raise TypeError(f"two message types named {cls.__name__}")
        Message.registry[cls.__name__] = cls

    @classmethod
    def type_name(cls) -> str:
        return cls.__name__


class Vec3(BaseModel):
    model_config = ConfigDict(extra="forbid")
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


class Pose(BaseModel):
    """Position and heading of a ground robot (roll and pitch are small; the IMU has them)."""

    model_config = ConfigDict(extra="forbid")
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    yaw: float = 0.0


class Box3D(BaseModel):
    """An oriented box: centre, size (length along yaw, width, height), yaw about z."""

    model_config = ConfigDict(extra="forbid")
    center: Vec3 = Field(default_factory=Vec3)
    size: Vec3 = Field(default_factory=Vec3)
    yaw: float = 0.0


class MotionState(StrEnum):
    UNKNOWN = "unknown"
    STATIC = "static"
    QUASI_STATIC = "quasi_static"
    DYNAMIC = "dynamic"


# --------------------------------------------------------------------------------------------
# Sensors


class PointCloud(Message):
    """One LiDAR sweep. `points` is (N, 3) x, y, z in `frame`; `intensity` is (N,) or empty."""

    frame: str = "lidar"
    points: Array("float32", (None, 3)) = Field(default_factory=lambda: np.zeros((0, 3), np.float32))
    intensity: Array("float32", (None,)) = Field(default_factory=lambda: np.zeros(0, np.float32))


class CameraInfo(Message):
    """Pinhole intrinsics and the camera's pose relative to the LiDAR (p = K·H·P)."""

    frame: str = "camera"
    width: int
    height: int
    K: Array("float64", (3, 3))
    T_camera_lidar: Array("float64", (4, 4))


class LidarInfo(Message):
    """Where the LiDAR sits on the robot (`T_base_lidar`, 4x4), published now and then by the
    robot driver so that every consumer uses the same mount (as a static transform would)."""

    frame: str = "base_link"
    T_base_lidar: Array("float64", (4, 4))


class Image(Message):
    """A camera image, (H, W, 3) uint8 RGB, for image-based detectors."""

    frame: str = "camera"
    rgb: Array("uint8", (None, None, 3))


class Detection2D(BaseModel):
    """One open-vocabulary detection: box in pixels (x1, y1, x2, y2), optional mask."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)
    label: str
    score: float
    box: tuple[float, float, float, float]
    mask: Array("bool", (None, None)) | None = None
    track_id: int | None = None


class Detections2D(Message):
    frame: str = "camera"
    width: int
    height: int
    detections: list[Detection2D] = Field(default_factory=list)


class FixQuality(StrEnum):
    NO_FIX = "no_fix"
    SINGLE = "single"
    RTK_FLOAT = "rtk_float"
    RTK_FIXED = "rtk_fixed"


class GnssFix(Message):
    frame: str = "gnss"
    lat: float
    lon: float
    alt: float = 0.0
    quality: FixQuality = FixQuality.SINGLE
    std_enu: tuple[float, float, float] = (1.0, 1.0, 2.0)


class Imu(Message):
    frame: str = "imu"
    angular_velocity: Vec3 = Field(default_factory=Vec3)
    linear_acceleration: Vec3 = Field(default_factory=Vec3)
    orientation: tuple[float, float, float, float] | None = None  # quaternion x, y, z, w


class WheelOdometry(Message):
    frame: str = "base_link"
    linear: float = 0.0
    angular: float = 0.0


# --------------------------------------------------------------------------------------------
# Perception


class EgoState(Message):
    """The robot's fused state: pose and velocity in `frame`, WGS84 position, 4x4 covariance
    of (x, y, z, yaw), and which sources fed it (so consumers see a GNSS dropout)."""

    frame: str = "map"
    pose: Pose = Field(default_factory=Pose)
    velocity: Vec3 = Field(default_factory=Vec3)
    yaw_rate: float = 0.0
    lat: float | None = None
    lon: float | None = None
    covariance: Array("float64", (4, 4)) = Field(default_factory=lambda: np.eye(4))
    sources: list[str] = Field(default_factory=list)


class ObjectObservation(BaseModel):
    """One open-vocabulary object seen in one camera frame, placed in the map by the LiDAR.
    `label` is what the detector called it this frame; `labels` every name its 2D track has
    been given so far (paraphrases of one thing), most frequent first. `points` is how many
    LiDAR points support the box."""

    model_config = ConfigDict(extra="forbid")
    track_id: int
    label: str
    labels: list[str] = Field(default_factory=list)
    score: float
    box: Box3D
    position: Vec3
    lat: float | None = None
    lon: float | None = None
    points: int = 0


class ObjectObservations(Message):
    frame: str = "map"
    observations: list[ObjectObservation] = Field(default_factory=list)


class StampedBox(BaseModel):
    model_config = ConfigDict(extra="forbid")
    stamp: float
    box: Box3D


HISTORY_COLUMNS = ("stamp", "x", "y", "z", "length", "width", "height", "yaw")


def history_rows(boxes: Any) -> np.ndarray:
    """(H, 8) rows of `HISTORY_COLUMNS` from StampedBoxes (or their dicts), oldest first."""
    rows = []
    for item in boxes:
        b = item if isinstance(item, StampedBox) else StampedBox.model_validate(item)
        c, s = b.box.center, b.box.size
        rows.append((b.stamp, c.x, c.y, c.z, s.x, s.y, s.z, b.box.yaw))
    return np.array(rows, dtype=np.float64).reshape(-1, len(HISTORY_COLUMNS))


_history_array = array_validator("float64", (None, len(HISTORY_COLUMNS)))


def _validate_history(value: Any) -> np.ndarray:
    if isinstance(value, np.ndarray):
        return _history_array(value)
    value = list(value)
    if value and not isinstance(value[0], StampedBox | dict):
        return _history_array(np.asarray(value, dtype=np.float64))  # rows, as JSON carries them
    return history_rows(value)  # StampedBoxes: what a producer keeps


class MoverTrack(BaseModel):
    """A LiDAR track with its velocity, motion state and recent boxes.

    `history` is an (H, 8) float64 array, one row per box, oldest first, with the columns of
    `HISTORY_COLUMNS` (the stamp, the centre, length / width / height, yaw); it travels as one
    block of bytes, where a list of box models cost more to check on every subscriber than
    everything else in the message (20 boxes of 30 tracks: 4.5 -> 0.3 ms a message). It
    takes StampedBoxes too; `boxes()` gives them back."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)
    track_id: int
    label: str = "unknown"
    box: Box3D
    velocity: Vec3 = Field(default_factory=Vec3)
    motion_state: MotionState = MotionState.UNKNOWN
    history: Annotated[
        np.ndarray,
        ArraySpec("float64", (None, len(HISTORY_COLUMNS))),
        PlainValidator(_validate_history),
        PlainSerializer(lambda a: a.tolist(), when_used="json"),
        WithJsonSchema({"type": "array", "description": "rows of " + ", ".join(HISTORY_COLUMNS)}),
    ] = Field(default_factory=lambda: np.zeros((0, len(HISTORY_COLUMNS))))

    def boxes(self, after: float = -np.inf) -> list[StampedBox]:
        """The history's boxes stamped after `after`, oldest first."""
        return [StampedBox(stamp=t, box=Box3D(center=Vec3(x=x, y=y, z=z), size=Vec3(x=length, y=width, z=height),
                                              yaw=yaw))
                for t, x, y, z, length, width, height, yaw in self.history[self.history[:, 0] > after].tolist()]


class MoverTracks(Message):
    SCHEMA_VERSION: ClassVar[int] = 2  # 2: each track's history one array
    frame: str = "map"
    tracks: list[MoverTrack] = Field(default_factory=list)


# --------------------------------------------------------------------------------------------
# Map


class MapInfo(Message):
    """The origin of the map frame (WGS84 degrees, metres) every `frame="map"` position is in,
    and the identity of the offline map it came from; published now and then by whoever drives
    the robot on that map (the simulator, a robot driver). Every service that loads a map
    compares its file's sha256 with `sha256` and refuses to run on another one."""

    SCHEMA_VERSION: ClassVar[int] = 2  # 2: the map's sha256 and bounds

    lat0: float
    lon0: float
    h0: float = 0.0
    source: str = ""  # the map file's path where its publisher loaded it
    sha256: str = Field("", max_length=64, description="SHA-256 of the map file's bytes (hex); '' if not known")
    # (south, west, north, east) WGS84 degrees of everything the map holds
    bounds: tuple[float, float, float, float] | None = None


# --------------------------------------------------------------------------------------------
# Graph

Scalar = str | int | float | bool | None


class NodeKind(StrEnum):
    OBJECT = "object"
    EGO = "ego"
    BUILDING = "building"
    CLUSTER = "cluster"
    STREET = "street"
    INTERSECTION = "intersection"
    PLACE = "place"


class GraphNode(BaseModel):
    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)
    id: str
    kind: NodeKind
    label: str = ""
    level: int = 0
    position: Vec3 = Field(default_factory=Vec3)
    lat: float | None = None
    lon: float | None = None
    first_seen: float | None = None
    last_seen: float | None = None
    observations: int = 0
    motion_state: MotionState = MotionState.UNKNOWN
    embedding: Array("float32", (None,)) | None = None
    attributes: dict[str, Scalar | list[Scalar]] = Field(default_factory=dict)


class GraphEdge(BaseModel):
    model_config = ConfigDict(extra="forbid")
    source: str
    target: str
    kind: str
    weight: float = 1.0


class GraphDelta(Message):
    """Changes since sequence number `seq - 1`. A replica that sees a gap fetches a snapshot."""

    frame: str = "map"
    seq: int
    upserted_nodes: list[GraphNode] = Field(default_factory=list)
    removed_nodes: list[str] = Field(default_factory=list)
    upserted_edges: list[GraphEdge] = Field(default_factory=list)
    removed_edges: list[tuple[str, str, str]] = Field(default_factory=list)


class GraphSnapshot(Message):
    """The graph at `seq`, or page `page` of `pages` of it: a large graph travels in pages (a
    payload has a size limit), fetched by `?seq=<seq>;page=<k>` (`shared.graph_replica`)."""

    SCHEMA_VERSION: ClassVar[int] = 2
    frame: str = "map"
    seq: int
    page: int = 0
    pages: int = 1
    nodes: list[GraphNode] = Field(default_factory=list)
    edges: list[GraphEdge] = Field(default_factory=list)


# --------------------------------------------------------------------------------------------
# Navigation


class NavGoal(Message):
    """A resolved goal: where to go, and the instruction it came from."""

    SCHEMA_VERSION: ClassVar[int] = 3  # 2: look_around; 3: search

    frame: str = "map"
    goal_id: str
    instruction: str = ""
    target_node: str | None = None
    target: Vec3
    lat: float | None = None
    lon: float | None = None
    tolerance_m: float = 2.0
    cancel: bool = False
    # on arrival, turn once on the spot before reporting it reached: the target is a thing that
    # may have moved or be new, and what the camera sees then may be a better match
    look_around: bool = False
    # where to look next, in order, once at the target with nothing better sent: the places
    # round the building of "the X by Y" when no X is mapped by it. The goal stays under way
    # while the robot goes from one to the next, and fails after the last; a better target
    # comes as the same goal sent again
    search: list[Vec3] = Field(default_factory=list)


class LLMSetting(Message):
    """Which language model the system uses now (set over HTTP on the retrieval service; the
    graph service follows it for its cluster summaries): the name of one of the profiles the
    operator configured (`llm.profiles`), never a URL, a variable or a key. A name the
    receiver does not know is refused and counted."""

    SCHEMA_VERSION: ClassVar[int] = 2  # 2: a profile's name instead of backend, URL and key variable

    profile: str = Field("embedded", max_length=40)


class NavState(StrEnum):
    IDLE = "idle"
    PLANNING = "planning"
    NAVIGATING = "navigating"
    REACHED = "reached"
    FAILED = "failed"
    CANCELLED = "cancelled"


class NavStatus(Message):
    goal_id: str | None = None
    state: NavState = NavState.IDLE
    reason: str = ""
    distance_remaining_m: float | None = None


class GlobalPlan(Message):
    """Waypoints (N, 3) in `frame`, and which router produced them."""

    frame: str = "map"
    goal_id: str
    waypoints: Array("float64", (None, 3))
    source: str = "road_network"
    length_m: float = 0.0


class LocalTrajectory(Message):
    """Reference states (N, 4) x, y, z, heading, at times `stamp + times[i]`."""

    frame: str = "map"
    goal_id: str | None = None
    states: Array("float64", (None, 4))
    times: Array("float64", (None,))


class ControlCommand(Message):
    """Unicycle command. `reason` says why it is what it is (tracking, estop, stale input...)."""

    frame: str = "base_link"
    linear: float = 0.0
    angular: float = 0.0
    reason: str = "tracking"


class EmergencyStop(Message):
    """Engaged (on `control/estop`, from anyone), the robot stops until the operator releases
    it with `engaged=False` on `operator/estop` (a release on `control/estop` is refused)."""

    engaged: bool = True
    source: str = ""
    reason: str = ""


class ControlStatus(Message):
    """What the controller did in one cycle, and why."""

    linear: float = 0.0
    angular: float = 0.0
    reason: str = ""
    stopped: bool = False  # the watchdog or the e-stop holds the robot
    solver_ok: bool | None = None  # None: no solve this cycle
    solve_ms: float | None = None
    obstacles: int = 0
    min_barrier: float | None = None  # the first step's barrier margin, h(x_1) - (1 - λ) h(x_0), m²


class ClockTick(Message):
    """Simulator time. `stamp` is the simulated time of tick `tick`."""

    tick: int
    dt: float
    lockstep: bool = False


class Health(Message):
    """Periodic self-report of a service (rates in messages per second)."""

    SCHEMA_VERSION: ClassVar[int] = 3  # 2: cpu_s; 3: subscribed, superseded

    robot: str
    service: str
    pid: int
    uptime_s: float
    # CPU seconds since the process started, every thread and the worker processes it runs
    # (over a stretch of simulated time: what the stack costs, whatever the machine's load)
    cpu_s: float = 0.0
    state: str = "ok"
    loop_lag_ms: float = 0.0
    rates_hz: dict[str, float] = Field(default_factory=dict)
    queue_depths: dict[str, int] = Field(default_factory=dict)
    dropped: dict[str, int] = Field(default_factory=dict)
    malformed: dict[str, int] = Field(default_factory=dict)
    # the keys it follows, with how many subscriptions of its own each (a payload on a key two
    # of them follow is counted by both)
    subscribed: dict[str, int] = Field(default_factory=dict)
    # samples a newest-only subscription let a newer one replace before it was read (by design:
    # the web map's inputs), never decoded
    superseded: dict[str, int] = Field(default_factory=dict)
    extra: dict[str, Scalar] = Field(default_factory=dict)


class EpisodeResult(Message):
    """The simulator's score of one finished task (ground truth: `causalnav/sim/truth/...`)."""

    # 2: the trail, the contacts' places, the target; 3: what each contact was with; 4: the free way
    SCHEMA_VERSION: ClassVar[int] = 4

    index: int
    task_id: str
    range: str | None = None
    instruction: str = ""
    success: bool
    spl: float
    path_length_m: float
    shortest_path_m: float
    collisions: int
    time_s: float
    timed_out: bool = False
    final_distance_m: float
    # the robot's shortest free way and SPL on it (None from an older simulator)
    free_path_m: float | None = None
    spl_free: float | None = None
    # the episode's picture, in the simulator's map frame (empty from an older simulator)
    trail: list[tuple[float, float]] = Field(default_factory=list, description="where the robot went, every 0.5 m")
    contacts_at: list[tuple[float, float]] = Field(default_factory=list, description="where each contact began")
    contacts_with: list[str] = Field(default_factory=list, description="what each contact was with: building, "
                                                                       "the object's label, pedestrian, vehicle, ...")
    target_xy: tuple[float, float] | None = None


class InitialPose(Message):
    """Where the robot is now, from outside its own estimate (an operator, a harness that
    placed it): perception forgets its estimate and its odometry's map and starts again here
    (`causalnav/<robot>/perception/initial_pose`). The pose is in the map frame."""

    pose: Pose


class Phase(StrEnum):
    DRIVING = "driving"
    EXPLORING = "exploring"
    EPISODE = "episode"
    DONE = "done"


class SimPhase(Message):
    """What the simulator is doing (`causalnav/sim/truth/phase`, on every change and again
    each `info_period_s` for late joiners): "exploring" (its autopilot drives the task area
    for perception and the graph), "episode" (task `index` of `count` has begun: a harness
    sends `instruction` as the goal), "done" (every task has run) or "driving" (no tasks).
    With `sim.episode_start=goal` an episode's clock starts only once the harness says its goal
    was posted (`EpisodeGoal`); until then `waiting_for_goal` and the robot is held where placed."""

    SCHEMA_VERSION: ClassVar[int] = 2  # 2: waiting_for_goal

    phase: Phase
    index: int = -1
    count: int = 0
    task_id: str = ""
    range: str | None = None
    instruction: str = ""
    explored_m: float = 0.0  # how far the exploration has driven
    route_m: float = 0.0  # how far it will drive in all (0: not exploring)
    started: float = 0.0  # sim time the phase began (an episode: the robot placed)
    waiting_for_goal: bool = False


class EpisodeGoal(Message):
    """A benchmark harness to the simulator (`causalnav/sim/episode/goal`): episode `index`'s
    instruction was posted and answered, with goal `goal_id`, or refused (`refused`, the API's
    reason); the episode's clock starts now. Sent again until the simulator's phase says the
    episode began (it takes the first and ignores the rest)."""

    index: int
    task_id: str = ""
    goal_id: str = ""
    refused: str = Field("", max_length=2000)


class Text(Message):
    """A plain note, for tools and tests (e.g. `causalnav monitor` smoke checks)."""

    text: str = ""
