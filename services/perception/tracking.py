"""3D multi-object tracking of LiDAR clusters: who moves, how fast, and how they behave.

Per scan: predict every track with a constant-velocity Kalman filter, associate the scan's
clusters to tracks by globally optimal assignment (Hungarian, scipy) within a gate, update the
matched tracks, start tentative tracks for the rest, and drop tracks unseen for a while. A
track is published once confirmed (seen `confirm_hits` times).

Motion state, with hysteresis so that noise does not flip it:
* DYNAMIC: moving now (speed above `moving_speed` for `switch_updates` updates in a row);
* STATIC: has only ever stood still (a pole, a bench);
* QUASI_STATIC: stands still now but has moved before (a car at a crossing, a parked scooter):
  the case a plain velocity threshold calls "static" and the graph must not trust.
Each track keeps its recent boxes (oldest first) for the graph's corridor filter.

A moving track's box is expressed along its heading: the yaw is that of its velocity and the
size is (extent along it, extent across it), whichever side of the cluster was the longer. A
LiDAR sees only the faces turned to it, so a car driving at the robot is a cluster 1.9 m wide
and 0.2 m deep. A fast mover (`vehicle_speed_mps`) that shows a car's width across its way or
a car's length along it is taken for a **vehicle** (for good: it stays one when it slows to a
stop), and its box grows to at least `vehicle_length_m` x `vehicle_width_m`, away from the
sensor along each axis, the faces seen staying where they were seen: the body behind a
windscreen is where the robot would be hit by it, and a box of the windscreen alone lets the
planner and the barriers think they are clear of the car once its front has gone past.

Pure: detections in, tracks out; time only from the detections' stamps.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from shared.messages import Box3D, MotionState, MoverTrack, MoverTracks, Vec3


@dataclass(frozen=True)
class Detection3D:
    """One cluster in the map frame: base-centre-free, box centre (x, y, z), size, yaw."""

    x: float
    y: float
    z: float
    size: tuple[float, float, float]
    yaw: float = 0.0
    label: str = "unknown"


def in_frame(size, from_yaw: float, to_yaw: float) -> np.ndarray:
    """A box's (length, width, height), its length along `from_yaw`, as the sides along and
    across `to_yaw`: swapped when its long side lies nearer across (a box has no front)."""
    out = np.asarray(size, float).copy()
    turn = abs(math.remainder(to_yaw - from_yaw, math.pi))
    if turn > math.pi / 4:
        out[0], out[1] = out[1], out[0]
    return out


@dataclass
class TrackerConfig:
    gate_m: float = 2.0  # association gate around the predicted position
    confirm_hits: int = 3
    max_missed_s: float = 0.6
    position_noise_m: float = 0.15  # measurement noise (cluster centroid jitter)
    acceleration_noise: float = 0.8  # m/s² (process noise of the constant-velocity model)
    moving_speed: float = 0.5  # m/s: above this, moving
    still_speed: float = 0.2  # m/s: below this, standing still (between the two: no change)
    switch_updates: int = 4  # consecutive updates needed to change motion state
    history: int = 20  # boxes kept per track
    # a vehicle's extent where only some of its faces are seen (the module's doc)
    vehicle_speed_mps: float = 3.0  # faster than anyone on foot
    vehicle_width_m: float = 1.7  # the least a vehicle's box is across its way
    vehicle_length_m: float = 4.5  # ... and along it
    vehicle_face_width_m: float = 1.3  # a face this wide across its way is a car's front or back, not a bike's
    vehicle_face_length_m: float = 3.0  # ... this long along it, a car's side


@dataclass
class Track:
    id: int
    state: np.ndarray  # x, y, vx, vy
    cov: np.ndarray
    z: float
    size: np.ndarray
    yaw: float
    label: str
    stamp: float
    hits: int = 1
    motion: MotionState = MotionState.UNKNOWN
    has_moved: bool = False
    vehicle: bool = False
    heading: float | None = None  # the yaw of its velocity when it last moved
    _fast: int = 0
    _slow: int = 0
    history: deque = field(default_factory=deque)  # rows of messages.HISTORY_COLUMNS

    @property
    def speed(self) -> float:
        return float(math.hypot(self.state[2], self.state[3]))


class MoverTracker:
    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.tracks: list[Track] = []
        self._next_id = 1
        self.stamp: float | None = None
        self._sensor_xy: tuple[float, float] | None = None

    # --- Kalman pieces ------------------------------------------------------------------------
    def _predict(self, track: Track, stamp: float) -> None:
        dt = stamp - track.stamp
        if dt <= 0:
            return
        F = np.array([[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1]], float)
        q = self.config.acceleration_noise**2
        G = np.array([[dt * dt / 2, 0], [0, dt * dt / 2], [dt, 0], [0, dt]])
        track.state = F @ track.state
        track.cov = F @ track.cov @ F.T + q * (G @ G.T)
        track.stamp = stamp

    def _update(self, track: Track, det: Detection3D) -> None:
        H = np.array([[1, 0, 0, 0], [0, 1, 0, 0]], float)
        R = np.eye(2) * self.config.position_noise_m**2
        innovation = np.array([det.x, det.y]) - H @ track.state
        S = H @ track.cov @ H.T + R
        K = track.cov @ H.T @ np.linalg.inv(S)
        track.state = track.state + K @ innovation
        track.cov = (np.eye(4) - K @ H) @ track.cov
        c = self.config
        if track.speed > c.moving_speed:
            track.heading = math.atan2(track.state[3], track.state[2])
        # a moving track's box lies along its way, a vehicle's along the way it last went
        yaw = track.heading if track.heading is not None and (track.vehicle or track.speed > c.moving_speed) else det.yaw
        # shape is not filtered by the KF: a slow average keeps the box steady, each size in
        # the frame of the new yaw
        track.size = 0.8 * in_frame(track.size, track.yaw, yaw) + 0.2 * in_frame(det.size, det.yaw, yaw)
        track.yaw = yaw
        track.z = 0.8 * track.z + 0.2 * det.z
        if det.label != "unknown":
            track.label = det.label
        if not track.vehicle and track.speed >= c.vehicle_speed_mps and yaw == track.heading:
            track.vehicle = track.size[1] >= c.vehicle_face_width_m or track.size[0] >= c.vehicle_face_length_m
        track.hits += 1
        self._classify(track)

    def _classify(self, track: Track) -> None:
        c = self.config
        speed = track.speed
        track._fast = track._fast + 1 if speed > c.moving_speed else 0
        track._slow = track._slow + 1 if speed < c.still_speed else 0
        if track._fast >= c.switch_updates:
            track.motion = MotionState.DYNAMIC
            track.has_moved = True
        elif track._slow >= c.switch_updates:
            track.motion = MotionState.QUASI_STATIC if track.has_moved else MotionState.STATIC

    # --- one scan -------------------------------------------------------------------------------
    def update(self, stamp: float, detections: list[Detection3D],
               sensor_xy: tuple[float, float] | None = None) -> MoverTracks:
        """Advance to `stamp` with this scan's clusters, seen from `sensor_xy` (map frame;
        without it a vehicle's box grows evenly about the faces seen); returns the confirmed
        tracks."""
        if self.stamp is not None and stamp <= self.stamp:
            raise ValueError(f"scan stamp {stamp} is not after the last one ({self.stamp})")
        self.stamp = stamp
        self._sensor_xy = sensor_xy
        c = self.config
        for track in self.tracks:
            self._predict(track, stamp)
        unmatched = set(range(len(detections)))
        if self.tracks and detections:
            predicted = np.array([t.state[:2] for t in self.tracks])
            measured = np.array([[d.x, d.y] for d in detections])
            cost = np.linalg.norm(predicted[:, None, :] - measured[None, :, :], axis=2)
            rows, cols = linear_sum_assignment(np.where(cost <= c.gate_m, cost, 1e6))
            for r, col in zip(rows, cols, strict=True):
                if cost[r, col] <= c.gate_m:
                    self._update(self.tracks[r], detections[col])
                    self._seen(self.tracks[r], stamp)
                    unmatched.discard(int(col))
        for i in sorted(unmatched):
            self.tracks.append(self._start(detections[i], stamp))
        self.tracks = [t for t in self.tracks if stamp - t.history[-1][0] <= c.max_missed_s]
        return self.message(stamp)

    def name_near(self, x: float, y: float, label: str, within_m: float) -> bool:
        """Give the nearest track within `within_m` of (x, y) a name (the camera's label for what
        stands there); LiDAR clusters carry none of their own."""
        best, best_d = None, within_m
        for track in self.tracks:
            d = math.hypot(track.state[0] - x, track.state[1] - y)
            if d <= best_d:
                best, best_d = track, d
        if best is None:
            return False
        best.label = label
        return True

    def _start(self, det: Detection3D, stamp: float) -> Track:
        cov = np.diag([self.config.position_noise_m**2] * 2 + [4.0, 4.0])  # velocity unknown
        track = Track(self._next_id, np.array([det.x, det.y, 0.0, 0.0]), cov, det.z,
                      np.asarray(det.size, float), det.yaw, det.label, stamp)
        track.history = deque(maxlen=self.config.history)
        self._next_id += 1
        self._seen(track, stamp)
        return track

    def _seen(self, track: Track, stamp: float) -> None:
        (x, y), (length, width) = self._footprint(track)
        track.history.append((stamp, x, y, float(track.z), length, width, float(track.size[2]), float(track.yaw)))

    def _footprint(self, track: Track) -> tuple[tuple[float, float], tuple[float, float]]:
        """The centre and (length, width) of the track's box on the ground: the faces seen,
        and for a vehicle the rest of it, away from the sensor (the module's doc)."""
        x, y = float(track.state[0]), float(track.state[1])
        length, width = float(track.size[0]), float(track.size[1])
        if not track.vehicle:
            return (x, y), (length, width)
        c = self.config
        ux, uy = math.cos(track.yaw), math.sin(track.yaw)
        along = across = 0.0  # with no sensor position: evenly about the faces seen
        if self._sensor_xy is not None:
            dx, dy = x - self._sensor_xy[0], y - self._sensor_xy[1]
            along, across = math.copysign(1.0, dx * ux + dy * uy), math.copysign(1.0, dy * ux - dx * uy)
        grow_l, grow_w = max(0.0, c.vehicle_length_m - length), max(0.0, c.vehicle_width_m - width)
        x += along * ux * grow_l / 2 - across * uy * grow_w / 2
        y += along * uy * grow_l / 2 + across * ux * grow_w / 2
        return (x, y), (length + grow_l, width + grow_w)

    @staticmethod
    def _box(track: Track) -> Box3D:
        """The box of the track's newest history row (`_seen` wrote it this scan)."""
        _, x, y, z, length, width, height, yaw = track.history[-1]
        return Box3D(center=Vec3(x=x, y=y, z=z), size=Vec3(x=length, y=width, z=height), yaw=yaw)

    def message(self, stamp: float) -> MoverTracks:
        tracks = [
            MoverTrack(
                track_id=t.id, label=t.label, box=self._box(t),
                velocity=Vec3(x=float(t.state[2]), y=float(t.state[3])),
                motion_state=t.motion, history=np.array(t.history, dtype=np.float64),
            )
            for t in self.tracks
            if t.hits >= self.config.confirm_hits and t.history[-1][0] == stamp
        ]
        return MoverTracks(stamp=stamp, tracks=tracks)
