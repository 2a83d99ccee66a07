"""Spinning LiDAR model (pure core: deterministic given the scene, the pose and a Generator).

The sensor frame is REP-103: x forward, y left, z up, origin at the optical centre. The
sensor sits on the robot at `LidarConfig.T_base_lidar`; the robot's base frame is its
ground-contact point with x forward (`base_link`). Ray directions are computed once, ring by
ring (ring 0 = lowest elevation), each ring sweeping azimuth from -π (behind) counter-
clockwise through 0 (ahead).

Per sweep: every ray is cast in the scene from the sensor's pose in the map; a ray returns a
point when it hit something, its noisy range (true range + N(0, range_noise_std)) lies within
[min_range, max_range], and it was not dropped (Bernoulli(dropout), independently per ray).
Points are `range × direction` in the sensor frame. Intensity in [0, 1] is
|cos(incidence)| · exp(-range / attenuation_m): bright for surfaces facing the sensor, dimmer
far away. The whole sweep is cast at one instant (no motion distortion within a sweep).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from services.sim.scene import Scene, pose_to_matrix, transform
from shared.messages import PointCloud

DEFAULT_LIDAR_HEIGHT_M = 1.0


def default_T_base_lidar() -> np.ndarray:
    """The LiDAR 1 m above the base, level, facing forward."""
    return transform(z=DEFAULT_LIDAR_HEIGHT_M)


@dataclass(frozen=True, eq=False)
class LidarConfig:
    channels: int = 32
    horizontal: int = 1024
    vertical_fov_deg: tuple[float, float] = (-25.0, 15.0)  # lowest, highest ring elevation
    max_range: float = 60.0
    min_range: float = 0.5
    range_noise_std: float = 0.02
    dropout: float = 0.01
    rate_hz: float = 10.0
    attenuation_m: float = 150.0
    T_base_lidar: np.ndarray = field(default_factory=default_T_base_lidar)

    def __post_init__(self) -> None:
        if self.channels < 1 or self.horizontal < 1:
            raise ValueError("a LiDAR needs at least one channel and one column")
        lo, hi = self.vertical_fov_deg
        if not -90.0 <= lo <= hi <= 90.0 or (self.channels > 1 and lo == hi):
            raise ValueError(f"vertical_fov_deg must be (low, high) within ±90°, got {(lo, hi)}")
        if not 0.0 <= self.min_range < self.max_range:
            raise ValueError("need 0 <= min_range < max_range")
        if self.range_noise_std < 0 or not 0.0 <= self.dropout < 1.0:
            raise ValueError("need range_noise_std >= 0 and 0 <= dropout < 1")
        if self.rate_hz <= 0 or self.attenuation_m <= 0:
            raise ValueError("rate_hz and attenuation_m must be positive")
        T = np.array(self.T_base_lidar, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError("T_base_lidar is a 4x4 matrix")
        object.__setattr__(self, "T_base_lidar", T)

    @property
    def rays_per_scan(self) -> int:
        return self.channels * self.horizontal


class LidarScan(NamedTuple):
    """One sweep, in the sensor frame. `instance_ids` is ground truth (the scene's ids)."""

    points: np.ndarray  # (N, 3) float32
    intensity: np.ndarray  # (N,) float32
    instance_ids: np.ndarray  # (N,) int32

    def to_message(self, stamp: float) -> PointCloud:
        return PointCloud(stamp=stamp, frame="lidar", points=self.points, intensity=self.intensity)


class Lidar:
    def __init__(self, config: LidarConfig | None = None) -> None:
        self.config = config = config or LidarConfig()
        lo, hi = (math.radians(a) for a in config.vertical_fov_deg)
        self.elevations = (
            np.linspace(lo, hi, config.channels) if config.channels > 1 else np.array([lo])
        )
        self.azimuths = -math.pi + np.arange(config.horizontal) * (2 * math.pi / config.horizontal)
        el, az = np.meshgrid(self.elevations, self.azimuths, indexing="ij")
        directions = np.stack(
            [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1
        )
        self.directions = directions.reshape(-1, 3)  # (channels * horizontal, 3), sensor frame
        self._directions32 = self.directions.astype(np.float32)
        self.ring = np.repeat(np.arange(config.channels), config.horizontal)
        self.column = np.tile(np.arange(config.horizontal), config.channels)

    def _mover_rays(self, scene: Scene, T: np.ndarray) -> np.ndarray | None:
        """Indices of the rays in the columns (azimuths) that cover a mover's bounding box,
        one column of margin each side: the others cannot reach a mover, so the movers'
        scene is cast for these alone. None (cast all) when a mover is on top of the sensor."""
        cfg = self.config
        corners = scene.mover_corners()
        if len(corners) == 0:
            return np.zeros(0, np.int64)
        p = ((corners.reshape(-1, 3) - T[:3, 3]) @ T[:3, :3]).reshape(-1, 8, 3)
        reach = np.hypot(p[..., 0], p[..., 1])
        if (reach.min(axis=1) < 0.5).any():
            return None
        keep = reach.min(axis=1) <= cfg.max_range
        p = p[keep]
        if len(p) == 0:
            return np.zeros(0, np.int64)
        az = np.arctan2(p[..., 1], p[..., 0])
        centre = np.arctan2(p[..., 1].mean(axis=1), p[..., 0].mean(axis=1))
        rel = (az - centre[:, None] + np.pi) % (2 * np.pi) - np.pi  # unwrapped around the box
        step = 2 * np.pi / cfg.horizontal
        first = np.floor((centre + rel.min(axis=1) + np.pi) / step).astype(int) - 1
        last = np.ceil((centre + rel.max(axis=1) + np.pi) / step).astype(int) + 1
        columns = np.zeros(cfg.horizontal, bool)
        for a, b in zip(first, last, strict=True):
            columns[np.arange(a, b + 1) % cfg.horizontal] = True
        cols = np.flatnonzero(columns)
        return (np.arange(cfg.channels)[:, None] * cfg.horizontal + cols[None, :]).ravel()

    def pose_in_map(self, robot_pose: Any) -> np.ndarray:
        """T_map_lidar for a robot pose (see `scene.pose_to_matrix`)."""
        return pose_to_matrix(robot_pose) @ self.config.T_base_lidar

    def scan(self, scene: Scene, robot_pose: Any, rng: np.random.Generator) -> LidarScan:
        """One sweep from `robot_pose`; `rng` draws the noise and the dropout (a fixed number
        of draws per sweep, so the stream does not depend on what was hit)."""
        cfg = self.config
        T = self.pose_in_map(robot_pose)
        directions_map = self._directions32 @ T[:3, :3].T.astype(np.float32)
        t, ids, normals = scene.cast_with_normals(T[:3, 3], directions_map, mover_rays=self._mover_rays(scene, T))
        n = len(t)
        noise = rng.standard_normal(n, dtype=np.float32) * np.float32(cfg.range_noise_std)
        kept = rng.random(n, dtype=np.float32) >= np.float32(cfg.dropout)
        r = t + noise
        keep = np.flatnonzero(np.isfinite(t) & kept & (r >= cfg.min_range) & (r <= cfg.max_range))
        # (take with indices: boolean indexing of (N, 3) arrays is ~10x slower in numpy)
        r = r[keep]
        points = self._directions32.take(keep, axis=0) * r[:, None]
        n_k, d_k = normals.take(keep, axis=0), directions_map.take(keep, axis=0)
        cos_incidence = np.abs(
            n_k[:, 0] * d_k[:, 0] + n_k[:, 1] * d_k[:, 1] + n_k[:, 2] * d_k[:, 2]
        )
        intensity = cos_incidence * np.exp(-r / np.float32(cfg.attenuation_m))
        return LidarScan(points, np.clip(intensity, 0.0, 1.0).astype(np.float32), ids[keep])
