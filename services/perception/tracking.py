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
        # shape is not filtered by the KF: a slow average keeps the box steady
        track.size = 0.8 * track.size + 0.2 * np.asarray(det.size, float)
        track.z = 0.8 * track.z + 0.2 * det.z
        track.yaw = math.atan2(track.state[3], track.state[2]) if track.speed > self.config.moving_speed else det.yaw
        if det.label != "unknown":
            track.label = det.label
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
    def update(self, stamp: float, detections: list[Detection3D]) -> MoverTracks:
        """Advance to `stamp` with this scan's clusters; returns the confirmed tracks."""
        if self.stamp is not None and stamp <= self.stamp:
            raise ValueError(f"scan stamp {stamp} is not after the last one ({self.stamp})")
        self.stamp = stamp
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
        x, y, _, _ = track.state
        track.history.append((stamp, float(x), float(y), float(track.z), *map(float, track.size[:3]), float(track.yaw)))

    @staticmethod
    def _box(track: Track) -> Box3D:
        return Box3D(
            center=Vec3(x=float(track.state[0]), y=float(track.state[1]), z=float(track.z)),
            size=Vec3(x=float(track.size[0]), y=float(track.size[1]), z=float(track.size[2])),
            yaw=float(track.yaw),
        )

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
