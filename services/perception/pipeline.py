"""Perception's orchestration: sensor messages in, ego state, mover tracks and object
observations out. Each input has one method; each returns the messages to publish.

    perception = Perception(options, frame, T_base_lidar)
    perception.on_gnss(fix) / on_imu(imu) / on_odometry(odom)   # → [EgoState]
    perception.on_cloud(cloud)                                  # → [EgoState, MoverTracks, ObjectObservations...]
    perception.on_detections(detections)                        # → [ObjectObservations] once a sweep pairs with it

Per LiDAR sweep:
  1. Movers: the ego estimate at the sweep's stamp places the LiDAR in the map (^wT_l); the
     ground is removed, clusters found and tracked with a constant-velocity Kalman filter; each
     track's velocity, motion state and box history are published.
  2. Beside it (in a child process, `odometry_runner`), LiDAR odometry (kiss-icp) registers
     the sweep; its base-frame increment goes into the ego filter next to GNSS, IMU and wheel
     odometry when the next sweep comes (`odometry_late`): the filter keeps the pose at this
     sweep for it, so the ego estimate and the tracks of this sweep go out without waiting for
     kiss-icp, and the increment still relates the two poses it measured. Always fused at the
     next sweep, never "when it is done", so the estimate is the same however fast the worker
     is. A failed registration only costs that increment: the filter carries on with the other
     sources.
  3. The sweep is kept for a moment to pair with camera frames taken near its stamp; frames
     wait until its pose has its increment in it.
Per camera frame:
  1. ByteTrack gives each detection a stable id across frames (eq. 1–2) and remembers the
     names each track was given.
  2. Paired with the sweep nearest in time (within `max_sync_s`), each tracked detection is
     lifted into the map (`objects.locate`, eq. 3–4) and published with its id, labels, box and
     WGS84 position; the label also names the mover track it stands in, if any.
A camera frame that arrives before its sweep waits (at most `max_pending_frames` of them).

Pure: no bus, no clock. Stage timings are taken only when a `timer` (e.g.
`time.perf_counter`) is given, and never change the output.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from collections import Counter, deque
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.perception.clustering import cluster, remove_ground
from services.perception.config import PerceptionOptions
from services.perception.ego import EgoEstimator
from services.perception.image_tracking import ImageTracker
from services.perception.lidar_odometry import LidarOdometry
from services.perception.objects import locate
from services.perception.tracking import MoverTracker
from shared.geodesy import EnuFrame
from shared.geometry import planar_transform, pose_matrix, transform_points
from shared.messages import (
    CameraInfo,
    Detections2D,
    EgoState,
    GnssFix,
    Imu,
    InitialPose,
    Message,
    MoverTracks,
    ObjectObservation,
    ObjectObservations,
    PointCloud,
    Vec3,
    WheelOdometry,
)


class _Done:
    """A result already there (the inline path), shaped like a Future."""

    def __init__(self, value: Any) -> None:
        self.value = value

    def result(self) -> Any:
        return self.value


_WORKER_ODOMETRY: LidarOdometry | None = None


def _start_worker(config: Any, T_base_lidar: np.ndarray, niceness: int = 0) -> None:
    global _WORKER_ODOMETRY
    if niceness:
        os.nice(niceness)
    _WORKER_ODOMETRY = LidarOdometry(config, T_base_lidar)


def _register(odometry: LidarOdometry, stamp: float, points: np.ndarray, timed: bool) -> tuple[Any, float | None, dict]:
    started = time.perf_counter() if timed else 0.0
    increment = odometry.register(stamp, points)
    return increment, (time.perf_counter() - started) * 1e3 if timed else None, dict(odometry.counts)


def _register_in_worker(stamp: float, points: np.ndarray, timed: bool) -> tuple[Any, float | None, dict, float]:
    # and the worker's CPU seconds so far: the service's health counts them with its own
    return (*_register(_WORKER_ODOMETRY, stamp, points, timed), time.process_time())


def _reset_in_worker() -> None:
    _WORKER_ODOMETRY.reset()


class OdometryRunner:
    """Where kiss-icp runs: `inline`, on a `thread`, or in a child `process`. kiss-icp holds the
    GIL while it registers, so only a process truly runs beside the mover pipeline (frame p50
    on 80 m of Helsinki: 35.4 ms inline, 27.9 ms on a thread, 26.4 ms in a process); the sweep
    is copied to it (~1 ms).
    The same sweeps give the same increments in every mode."""

    def __init__(self, mode: str, config: Any, T_base_lidar: np.ndarray, timer: Callable[[], float] | None,
                 niceness: int = 0) -> None:
        self.mode, self.timed = mode, timer is not None
        self.counts: dict[str, int] = {}
        self.worker_cpu_s = 0.0  # the child process's CPU seconds, as of its latest registration
        self._local = LidarOdometry(config, T_base_lidar) if mode != "process" else None
        if mode == "process":
            self._pool: Any = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                                  initializer=_start_worker, initargs=(config, T_base_lidar, niceness))
            self._pool.submit(int).result()  # start it now (a second or two), not on the first sweep
        elif mode == "thread":
            self._pool = ThreadPoolExecutor(1, "lidar-odometry")
        else:
            self._pool = None

    def submit(self, stamp: float, points: np.ndarray) -> Any:
        if self.mode == "process":
            future = self._pool.submit(_register_in_worker, stamp, np.ascontiguousarray(points), self.timed)
        elif self.mode == "thread":
            future = self._pool.submit(_register, self._local, stamp, points, self.timed)
        else:
            future = _Done(_register(self._local, stamp, points, self.timed))
        return _Counted(self, future)

    def reset(self) -> None:
        """Forget the odometry's map and its last pose (in whichever place it runs; after the
        sweeps already submitted, which are registered first)."""
        if self.mode == "process":
            self._pool.submit(_reset_in_worker).result()
        elif self.mode == "thread":
            self._pool.submit(self._local.reset).result()
        else:
            self._local.reset()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class _Counted:
    """A registration's future that, once read, leaves the runner with the latest counts."""

    def __init__(self, runner: OdometryRunner, future: Any) -> None:
        self.runner, self.future = runner, future

    def result(self) -> tuple[Any, float | None]:
        increment, ms, counts, *cpu_s = self.future.result()
        self.runner.counts = counts
        if cpu_s:
            self.runner.worker_cpu_s = cpu_s[0]
        return increment, ms


@dataclass
class _Sweep:
    stamp: float
    points: np.ndarray  # LiDAR frame
    T_map_lidar: np.ndarray
    settled: bool = True  # False while its LiDAR-odometry increment is still to be fused


@dataclass
class _Registration:
    stamp: float  # the sweep's
    future: _Counted


@dataclass
class Perception:
    options: PerceptionOptions
    frame: EnuFrame
    T_base_lidar: np.ndarray
    timer: Callable[[], float] | None = None
    camera: CameraInfo | None = None
    counts: Counter = field(default_factory=Counter)
    stage_ms: dict[str, float] = field(default_factory=dict)  # of the latest sweep / frame

    def __post_init__(self) -> None:
        o = self.options
        self.T_base_lidar = np.asarray(self.T_base_lidar, np.float64)
        self.ego = EgoEstimator(self.frame, o.ego)
        self.odometry = (OdometryRunner(o.odometry_runner, o.odometry, self.T_base_lidar, self.timer, o.odometry_niceness)
                         if o.lidar_odometry else None)
        self._sweeps_seen = 0  # which sweeps kiss-icp registers (`odometry_every`)
        self._registration: _Registration | None = None  # the sweep whose increment is to be fused
        self.movers = MoverTracker(o.movers)
        self.image_tracker = ImageTracker(o.image_tracking)
        self._sweeps: deque[_Sweep] = deque(maxlen=4)
        self._pending: deque[Detections2D] = deque()
        self._ego_published: float = -math.inf
        self.last_tracked_frame: Detections2D | None = None

    # ---------------------------------------------------------------- timing
    def _tick(self) -> float:
        return self.timer() if self.timer is not None else 0.0

    def _lap(self, stage: str, since: float) -> float:
        if self.timer is None:
            return 0.0
        now = self.timer()
        self.stage_ms[stage] = (now - since) * 1e3
        return now

    # ---------------------------------------------------------------- ego
    def _ego_message(self, stamp: float) -> list[Message]:
        """The ego state at `stamp`, once per stamp (the sources share ticks)."""
        if not self.ego.initialised or stamp <= self._ego_published:
            return []
        self._ego_published = stamp
        return [self.ego.state_message(stamp)]

    def on_gnss(self, fix: GnssFix) -> list[Message]:
        self.ego.update_gnss(fix)
        return []

    def on_imu(self, imu: Imu) -> list[Message]:
        self.ego.update_imu(imu)
        return self._ego_message(imu.stamp)

    def on_initial_pose(self, initial: InitialPose) -> list[Message]:
        """Relocalise: the robot is at `initial.pose` now (it was placed there). The estimate,
        the odometry's local map, the mover tracks and the unpaired sweeps and frames all
        describe the old place, and are forgotten; the estimate starts again at the pose."""
        pose = initial.pose
        self.ego.reset()
        self.ego.initialise(initial.stamp, pose.x, pose.y, pose.yaw)
        if self.odometry is not None:
            self.odometry.reset()
        self._registration = None  # an increment of the old place
        self.movers = MoverTracker(self.options.movers)
        self._sweeps.clear()
        self._pending.clear()
        self.counts["relocalised"] += 1
        # published even at a stamp already published for the old place: this one replaces it
        self._ego_published = max(self._ego_published, initial.stamp)
        return [self.ego.state_message(initial.stamp)]

    def on_odometry(self, odometry: WheelOdometry) -> list[Message]:
        self.ego.update_odometry(odometry)
        return []

    def _ground_z(self, T_map_lidar: np.ndarray) -> float:
        """The ground's height in the map under the robot: the base sits on it."""
        return float(T_map_lidar[2, 3] - self.T_base_lidar[2, 3])

    def T_map_lidar(self, stamp: float) -> np.ndarray | None:
        if not self.ego.initialised:
            return None
        return pose_matrix(self.ego.state_message(stamp).pose) @ self.T_base_lidar

    # ---------------------------------------------------------------- LiDAR
    def on_cloud(self, cloud: PointCloud) -> list[Message]:
        out: list[Message] = []
        points = np.asarray(cloud.points)
        late = self.options.odometry_late
        # the increment of the sweep registered before this one: here, after the same messages
        # every time, however soon the worker finished
        if self._registration is not None:
            self._fuse(self._registration)
            self._registration = None
        # LiDAR odometry and the mover pipeline are independent: the movers are placed with the
        # ego estimate from before this sweep's increment (a tenth of a second of IMU and wheel
        # prediction), so the two run side by side
        registration = None
        if self.odometry is not None and self._sweeps_seen % self.options.odometry_every == 0:
            registration = _Registration(cloud.stamp, self.odometry.submit(cloud.stamp, points))
            if late:
                self.ego.mark_pose(cloud.stamp)
        self._sweeps_seen += 1
        T_map_lidar = self.T_map_lidar(cloud.stamp)
        tracks = None
        if T_map_lidar is None:
            self.counts["sweeps_before_ego"] += 1
        elif self.movers.stamp is not None and cloud.stamp <= self.movers.stamp:
            self.counts["sweeps_out_of_order"] += 1
            T_map_lidar = None
        else:
            tracks = self._track_movers(cloud.stamp, points, T_map_lidar)
        if registration is not None:
            if late:
                self._registration = registration
            else:
                self._fuse(registration)
        if T_map_lidar is None:
            return out
        out += self._ego_message(cloud.stamp)
        out.append(tracks)
        self._sweeps.append(_Sweep(cloud.stamp, points, self.T_map_lidar(cloud.stamp),
                                   settled=registration is None or not late))
        while self._pending and (message := self._pair(self._pending[0])) is not None:
            self._pending.popleft()
            out.extend(message)
        return out

    def _fuse(self, registration: _Registration) -> None:
        """A sweep's LiDAR-odometry increment into the ego filter (waiting for the worker if it
        is not done); the sweep, if kept, then takes the pose the increment gave it."""
        t = self._tick()
        increment, ms = registration.future.result()
        self._lap("odometry_wait_ms", t)
        if ms is not None:
            self.stage_ms["lidar_odometry_ms"] = ms
        if increment is not None and self.ego.initialised:
            self.ego.update_relative_pose(increment.stamp, increment.dx, increment.dy, increment.dyaw,
                                          increment.cov, stamp_from=increment.stamp_from)
        for sweep in self._sweeps:
            if sweep.stamp == registration.stamp and not sweep.settled:
                anchor = self.ego.anchor_pose()  # the pose this increment ended at
                if anchor is not None and abs(anchor[0] - sweep.stamp) <= 1e-6:
                    _, x, y, yaw = anchor
                    sweep.T_map_lidar = planar_transform(x, y, yaw, self.options.ego.z) @ self.T_base_lidar
                sweep.settled = True

    def _track_movers(self, stamp: float, points: np.ndarray, T_map_lidar: np.ndarray) -> MoverTracks:
        t = self._tick()
        in_map = transform_points(points, T_map_lidar)
        above = remove_ground(in_map, self.options.clustering)
        ground_z = self._ground_z(T_map_lidar)
        clusters = cluster(above, (float(T_map_lidar[0, 3]), float(T_map_lidar[1, 3])), self.options.clustering, ground_z)
        t = self._lap("clustering_ms", t)
        tracks = self.movers.update(stamp, clusters, (float(T_map_lidar[0, 3]), float(T_map_lidar[1, 3])))
        self._lap("mover_tracking_ms", t)
        return tracks

    # ---------------------------------------------------------------- camera
    def on_camera_info(self, info: CameraInfo) -> None:
        self.camera = info

    def on_detections(self, detections: Detections2D) -> list[Message]:
        t = self._tick()
        tracked = self.image_tracker.update(detections)
        self.last_tracked_frame = tracked  # for scoring: aligned with the frame's detections
        self._lap("image_tracking_ms", t)
        paired = self._pair(tracked)
        if paired is not None:
            return paired
        self._pending.append(tracked)
        while len(self._pending) > self.options.max_pending_frames:
            self._pending.popleft()
            self.counts["frames_unpaired"] += 1
        return []

    def _pair(self, detections: Detections2D) -> list[Message] | None:
        """Observations from this frame and its sweep; None while its sweep may still come."""
        if self.camera is None:
            self.counts["frames_without_camera_info"] += 1
            return []
        newest = self._sweeps[-1].stamp if self._sweeps else -math.inf
        sweep = min(self._sweeps, key=lambda s: abs(s.stamp - detections.stamp), default=None)
        if sweep is None or abs(sweep.stamp - detections.stamp) > self.options.max_sync_s:
            if newest < detections.stamp + self.options.max_sync_s:
                return None  # a sweep near this frame may be on its way
            self.counts["frames_unpaired"] += 1
            return []
        if not sweep.settled:
            return None  # its pose is still to take its increment (at the next sweep)
        return [self._observe(detections, sweep)]

    def _observe(self, detections: Detections2D, sweep: _Sweep) -> ObjectObservations:
        t = self._tick()
        tracked = [d for d in detections.detections if d.track_id is not None]
        T_at_image = self.T_map_lidar(detections.stamp)
        ground_z = self._ground_z(sweep.T_map_lidar)
        located = locate(tracked, sweep.points, self.camera, sweep.T_map_lidar, ground_z,
                         self.options.localizer, T_map_lidar_at_image=T_at_image)
        observations = []
        for obj in located:
            det = obj.detection
            (x, y, z), box = obj.box.center, obj.box.message()
            lat, lon, _ = self.frame.to_wgs84(x, y, z)
            labels = self.image_tracker.labels(det.track_id) or [det.label]
            observations.append(ObjectObservation(
                track_id=det.track_id, label=det.label, labels=labels, score=det.score, box=box,
                position=Vec3(x=x, y=y, z=z), lat=float(lat), lon=float(lon), points=obj.points,
            ))
            self.movers.name_near(x, y, labels[0], self.options.label_movers_within_m)
        self.counts["objects_observed"] += len(observations)
        self._lap("objects_ms", t)
        return ObjectObservations(stamp=detections.stamp, observations=observations)

    def ego_state(self, stamp: float) -> EgoState | None:
        return self.ego.state_message(stamp) if self.ego.initialised else None

    def close(self) -> None:
        """Stop the odometry worker (a child process by default)."""
        if self.odometry is not None:
            self.odometry.close()

    def health(self) -> dict[str, Any]:
        """Figures for the service's health message."""
        figures: dict[str, Any] = {k: int(v) for k, v in self.counts.items()}
        figures.update({f"ego_{k}": int(v) for k, v in self.ego.counts.items() if v})
        if self.odometry is not None:
            figures.update({f"lidar_odometry_{k}": int(v) for k, v in self.odometry.counts.items() if v})
        figures["mover_tracks"] = len(self.movers.tracks)
        return figures

    def worker_cpu_s(self) -> dict[str, float]:
        """CPU seconds of the worker processes (kiss-icp's, when it runs in one)."""
        if self.odometry is None or self.odometry.mode != "process":
            return {}
        return {"lidar_odometry": self.odometry.worker_cpu_s}
