"""LiDAR odometry: kiss-icp scan-to-map registration, turned into body-frame pose increments of
the robot base for the ego EKF (`EgoEstimator.update_relative_pose`). Pure core: no Zenoh, no
clock, no I/O; the same scans with the same stamps give the same increments.

Per scan: drop non-finite rows, out-of-range points and (by default) the ground; register the
rest with kiss-icp (`KissICP.register_frame`: constant-velocity guess, point-to-point ICP
against its voxel map, adaptive threshold); turn the LiDAR pose change into the base's
``Δ = inv(B_prev) · B`` with ``B = L · inv(T_base_lidar)``; check it; hand back
``(dx, dy, dyaw)`` from Δ with a covariance.

Why the ground goes (`ground_clearance_m`): on a flat ground the rings of a spinning LiDAR are
circles that travel with the sensor, so in every scan they sit at the same ranges. To
point-to-point ICP they are thousands of correspondences that say "you did not move": on the
simulator's perfectly flat ground kiss-icp with the ground in it registers about half of the
true forward motion (0.06 m of 0.12 m per scan). The walls, poles and parked things above the
ground carry x, y and yaw; z drifts (it is not reported). Set it to None for a LiDAR whose
base frame is not on the ground, or on rough terrain where the ground has texture.

Why the covariance looks at the geometry: the same effect returns in a street of long, flat
facades. Nothing in the scan fixes the motion along the street, and the rays, fired at the
same azimuths every sweep, hit the walls at points that travel with the sensor: kiss-icp then
reports standing still, with a perfect fit. So the covariance is the nominal one (a floor plus
a part proportional to the motion, measured on the simulator with margin) inflated along the
directions the scan does not constrain: `planar_information` sums the point-to-plane
information ``J^T J``, ``J = (n_x, n_y, p_x n_y - p_y n_x)``, of the registration points over
local normals; along an eigen-direction where it falls to a fraction f of
`reference_information` (per point) the standard deviation is multiplied by
``f ** -inflation_power``. In such a street the EKF then follows the wheels, as it should. The
increment itself is not corrected: `pose` drifts there, and says so.

Why not trust every answer: ICP always returns *a* pose. A scan translated by 20 m converges
to a small, plausible-looking motion, so a bound on the increment (`max_translation_m`,
`max_rotation_rad`) is not enough; the registered scan must also overlap the previous one
(`min_overlap`: the fraction of its registration points within `overlap_distance_m` of the
previous scan's points; a pedestrian walking into the sensor fails it too). A scan that fails
either check, or makes kiss-icp raise, has been taken into kiss-icp's map: that kiss-icp is
thrown away and a fresh one is seeded with the last `reseed_scans` good scans at their poses,
so the next increment still runs from the last good scan (``stamp_from``) and nothing is lost
but the bad scan; with ``reseed_scans = 0``, or after a silence longer than `max_gap_s`, the
next good scan anchors afresh (None, then increments again). A scan with fewer than
`min_points` usable points never reaches kiss-icp and resets nothing. A scan whose stamp does
not increase is a duplicate or out of order: dropped, counted, nothing reset. All in `counts`.

kiss-icp quirks guarded against: it aborts the process (a Sophus assertion, not an exception)
on NaN poses, e.g. when deskewing with per-point timestamps that are all equal (it normalises
them by max - min, so any time base works otherwise); so only finite points reach it, and
timestamps only when spread. Its first scans after an anchor are biased towards no motion
(20-30 % short: the map is one sparse scan), so the first `warmup_scans` increments after an
anchor get their standard deviations multiplied by `warmup_inflation`.

`pose` is the product of the reported increments (the base pose in the odometry frame; the
motion across an anchoring is unknown and left out). Timing is the caller's business.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from kiss_icp.config import KISSConfig
from kiss_icp.config.config import (
    AdaptiveThresholdConfig,
    DataConfig,
    MappingConfig,
    RegistrationConfig,
)
from kiss_icp.kiss_icp import KissICP
from kiss_icp.voxelization import voxel_down_sample
from scipy.spatial import cKDTree

COUNTERS = (
    "used",  # an increment was returned
    "anchored",  # a scan started a fresh kiss-icp (the first, or the first after a reset)
    "bad_stamp",  # not finite, or not after the previous scan: dropped, nothing reset
    "gap",  # more than max_gap_s after the last registered scan: reset, anchored afresh
    "failed_points",  # fewer than min_points usable points
    "failed_jump",  # an increment beyond max_translation_m / max_rotation_rad
    "failed_fit",  # the registered scan does not overlap the previous one
    "failed_icp",  # kiss-icp raised
    "reseeded",  # after a failure, kiss-icp rebuilt from the recent good scans
    "nonfinite_points",  # rows with a NaN / inf coordinate, dropped (points, not scans)
)


@dataclass
class LidarOdometryConfig:
    # kiss-icp (defaults for a 32-ring, 60 m outdoor LiDAR at 10 Hz on a walking-speed robot)
    voxel_size_m: float = 1.0  # kiss-icp would take max_range / 100 = 0.6 m: half as fast, no more accurate here; coarser (1.2 m) loses the sparse campus
    # more accurate on the simulator
    min_range_m: float = 0.5
    max_range_m: float = 60.0
    # kiss-icp's own defaults are 500 iterations and convergence 1e-4. With 20 and 1e-3 a scan
    # registers in 0.7 of the time (28.5 -> 20.6 ms a scan on 2 cores, 150 m of the default
    # map), with a smaller per-scan error (p95 39 -> 33 mm) and less drift (0.21 % -> 0.08 % at
    # the route's end): at walking speed the constant-velocity guess is close and ICP
    # converges in a few iterations. Fewer points a voxel is faster still (10: 16.9 ms) but
    # noisier per scan (42 mm; 5: 53 mm) than the covariance below is calibrated for
    max_points_per_voxel: int = 20
    max_threads: int = 1  # 0 = all cores; kiss-icp's registration is parallel (TBB)
    max_iterations: int = 20
    convergence: float = 1e-3
    initial_threshold_m: float = 2.0  # adaptive threshold before any motion is seen
    min_motion_m: float = 0.1  # model deviations below this do not feed the threshold
    deskew: bool = False  # the simulator casts a sweep at one instant; a real spinning LiDAR
    # wants True with per-point timestamps
    # what the scan keeps
    ground_clearance_m: float | None = 0.3  # drop points below this height in the base frame
    min_points: int = 200  # usable points after filtering; fewer: failure
    # plausibility
    max_gap_s: float = 1.0  # a longer silence: anchor afresh
    max_translation_m: float = 1.0  # per scan (10 m/s at 10 Hz)
    max_rotation_rad: float = 0.5  # per scan (5 rad/s at 10 Hz)
    min_overlap: float = 0.5
    overlap_distance_m: float = 1.0
    # the increment's noise (standard deviations)
    translation_std_m: float = 0.006  # floor, each of dx and dy
    translation_std_per_m: float = 0.03  # share of the translation
    yaw_std_rad: float = 0.0005  # floor
    yaw_std_per_rad: float = 0.02  # share of the rotation
    yaw_std_per_m: float = 0.002  # rad per metre travelled
    warmup_scans: int = 10  # after an anchor, these increments get their std multiplied by
    warmup_inflation: float = 5.0
    # geometry: point-to-plane information per registration point (see `planar_information`)
    reference_information: float = 0.4  # for x and y: below it, a corridor-like scene
    reference_information_yaw_m2: float = 20.0
    inflation_power: float = 2.0  # std × (reference / information) ** this, below the reference
    max_inflation: float = 100.0  # of the standard deviation
    normal_neighbours: int = 10
    normal_radius_m: float = 1.5
    planarity: float = 0.1  # smallest / middle eigenvalue of a neighbourhood below this: a plane
    # after a failure: rebuild kiss-icp's map from this many recent good scans (0: anchor afresh)
    reseed_scans: int = 10

    def kiss_config(self) -> KISSConfig:
        """The kiss-icp configuration this stands for."""
        return KISSConfig(
            data=DataConfig(max_range=self.max_range_m, min_range=self.min_range_m, deskew=self.deskew),
            mapping=MappingConfig(voxel_size=self.voxel_size_m, max_points_per_voxel=self.max_points_per_voxel),
            registration=RegistrationConfig(
                max_num_iterations=self.max_iterations, convergence_criterion=self.convergence,
                max_num_threads=self.max_threads,
            ),
            adaptive_threshold=AdaptiveThresholdConfig(
                initial_threshold=self.initial_threshold_m, min_motion_th=self.min_motion_m,
            ),
        )


@dataclass(frozen=True, eq=False)
class OdometryIncrement:
    """The pose of the base at `stamp` in the base frame at `stamp_from` (x forward, y left,
    yaw CCW), with the 3x3 covariance of (dx, dy, dyaw): what `update_relative_pose` takes."""

    stamp: float
    stamp_from: float
    dx: float
    dy: float
    dyaw: float
    cov: np.ndarray  # (3, 3)
    overlap: float = math.nan  # share of the scan within overlap_distance_m of the previous one
    constraint: float = math.nan  # the scan's weakest information relative to the reference


def yaw_of(T: np.ndarray) -> float:
    return math.atan2(float(T[1, 0]), float(T[0, 0]))


def rotation_angle(T: np.ndarray) -> float:
    """The angle of a 4x4 transform's rotation (axis-angle magnitude)."""
    c = (float(np.trace(T[:3, :3])) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, c)))


class LidarOdometry:
    """Feed `register` the scans in order; it returns the base's increment since the last
    registered scan, or None (the first scan anchors; failures are counted in `counts`)."""

    def __init__(self, config: LidarOdometryConfig | None = None, T_base_lidar: np.ndarray | None = None) -> None:
        self.config = config or LidarOdometryConfig()
        T = np.eye(4) if T_base_lidar is None else np.array(T_base_lidar, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError("T_base_lidar must be a finite 4x4 matrix")
        self.T_base_lidar = T
        self._T_lidar_base = np.linalg.inv(T)
        self.counts: dict[str, int] = dict.fromkeys(COUNTERS, 0)
        self.pose = np.eye(4)  # the base in the odometry frame: the product of the increments
        self._last_stamp: float | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the map and the recent scans; the next usable scan anchors a fresh kiss-icp
        (`pose` and `counts` are kept)."""
        self._icp: KissICP | None = None
        self._anchor_stamp: float | None = None  # the stamp of the last registered scan
        self._L_prev = np.eye(4)  # its LiDAR pose in kiss-icp's frame
        self._delta_prev = np.eye(4)  # kiss-icp's constant-velocity model after it
        self._prev_tree: cKDTree | None = None
        self._recent: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=max(self.config.reseed_scans, 1))
        self._since_anchor = 0

    @property
    def anchored(self) -> bool:
        """Whether the next scan can give an increment (a previous scan to relate it to)."""
        return self._anchor_stamp is not None

    # ------------------------------------------------------------------ registration

    def register(self, stamp: float, points: np.ndarray, timestamps: np.ndarray | None = None) -> OdometryIncrement | None:
        """Register one scan: `points` (N, 3) in the LiDAR frame, `timestamps` (N,) per point
        (used only with `deskew`). Returns the base's increment since the last registered
        scan, or None: for a scan that anchors, and on a failure (counted)."""
        stamp = float(stamp)
        if not math.isfinite(stamp) or (self._last_stamp is not None and stamp <= self._last_stamp):
            self.counts["bad_stamp"] += 1
            return None
        self._last_stamp = stamp
        if self.anchored and stamp - float(self._anchor_stamp) > self.config.max_gap_s:
            self.counts["gap"] += 1
            self.reset()
        raw = np.asarray(points)
        keep = self._keep_mask(raw)
        if keep is None or int(keep.sum()) < self.config.min_points:
            self.counts["failed_points"] += 1  # kiss-icp never saw it: its map is intact
            return None
        frame = np.ascontiguousarray(raw.astype(np.float64, copy=False)[keep])
        times = self._timestamps(timestamps, len(keep), keep)
        if not self.anchored:
            self._anchor(stamp, frame, times)
            return None
        try:
            _, source = self._icp.register_frame(frame, times)
            L = np.asarray(self._icp.last_pose, dtype=np.float64)
        except Exception:  # noqa: BLE001 - whatever the pybind layer raises
            return self._fail("failed_icp")
        if not np.all(np.isfinite(L)):
            return self._fail("failed_icp")
        D_lidar = np.linalg.inv(self._L_prev) @ L
        D = self.T_base_lidar @ D_lidar @ self._T_lidar_base
        c = self.config
        if float(np.linalg.norm(D[:3, 3])) > c.max_translation_m or rotation_angle(D) > c.max_rotation_rad:
            return self._fail("failed_jump")
        overlap = self._overlap(np.asarray(source), D_lidar)
        if overlap < c.min_overlap:
            return self._fail("failed_fit")
        tree = cKDTree(frame)
        information = self.planar_information(np.asarray(source), frame, tree)
        cov, constraint = self.covariance(D, information, warm=self._since_anchor >= c.warmup_scans)
        increment = OdometryIncrement(
            stamp=stamp, stamp_from=float(self._anchor_stamp), dx=float(D[0, 3]), dy=float(D[1, 3]),
            dyaw=yaw_of(D), cov=cov, overlap=overlap, constraint=constraint,
        )
        self._since_anchor += 1
        self._remember(stamp, L, frame, tree)
        self.pose = self.pose @ D
        self.counts["used"] += 1
        return increment

    # ------------------------------------------------------------------ helpers

    def _keep_mask(self, raw: np.ndarray) -> np.ndarray | None:
        """Rows kiss-icp gets: finite, within range, above the ground (None: not an (N, 3) array)."""
        if raw.ndim != 2 or raw.shape[1] != 3 or not np.issubdtype(raw.dtype, np.number):
            return None
        p = raw.astype(np.float64, copy=False)
        finite = np.isfinite(p).all(axis=1)
        self.counts["nonfinite_points"] += int(len(p) - finite.sum())
        c = self.config
        with np.errstate(invalid="ignore"):
            r = np.linalg.norm(p, axis=1)
            keep = finite & (r >= c.min_range_m) & (r <= c.max_range_m)
            if c.ground_clearance_m is not None:
                height = p @ self.T_base_lidar[2, :3] + self.T_base_lidar[2, 3]
                keep &= height > c.ground_clearance_m
        return keep

    def _timestamps(self, timestamps: np.ndarray | None, n_points: int, keep: np.ndarray) -> np.ndarray:
        """Per-point times for deskewing, or an empty array (kiss-icp then does not deskew)."""
        if not self.config.deskew or timestamps is None:
            return np.zeros(0)
        ts = np.asarray(timestamps, dtype=np.float64).ravel()
        if len(ts) != n_points:
            return np.zeros(0)
        ts = ts[keep]
        # kiss-icp divides by (max - min): equal stamps give NaN poses and an abort
        if len(ts) == 0 or not np.all(np.isfinite(ts)) or float(ts.max() - ts.min()) <= 0.0:
            return np.zeros(0)
        return np.ascontiguousarray(ts)

    def _anchor(self, stamp: float, frame: np.ndarray, times: np.ndarray) -> None:
        self._icp = KissICP(self.config.kiss_config())
        try:
            self._icp.register_frame(frame, times)
        except Exception:  # noqa: BLE001
            self._fail("failed_icp")
            return
        self._since_anchor = 0
        self._remember(stamp, np.asarray(self._icp.last_pose, dtype=np.float64), frame)
        self.counts["anchored"] += 1

    def _remember(self, stamp: float, L: np.ndarray, frame: np.ndarray, tree: cKDTree | None = None) -> None:
        """The scan just registered becomes the one the next increment starts from."""
        self._anchor_stamp = stamp
        self._L_prev = L
        self._delta_prev = np.asarray(self._icp.last_delta, dtype=np.float64)
        self._prev_tree = cKDTree(frame) if tree is None else tree
        if self.config.reseed_scans > 0:
            self._recent.append((L, voxel_down_sample(frame, 0.5 * self.config.voxel_size_m)))

    def _fail(self, reason: str) -> None:
        """kiss-icp took in a bad scan: replace it, seeded with the recent good scans (the next
        increment then still starts from the last good scan), or anchor afresh."""
        self.counts[reason] += 1
        if self.config.reseed_scans <= 0 or not self._recent:
            self.reset()
            return None
        icp = KissICP(self.config.kiss_config())
        for L, points in self._recent:
            icp.local_map.update(points, L)
        icp.last_pose, icp.last_delta = self._L_prev.copy(), self._delta_prev.copy()
        self._icp = icp
        self.counts["reseeded"] += 1
        return None

    def planar_information(self, source: np.ndarray, frame: np.ndarray, tree: cKDTree) -> np.ndarray:
        """The mean point-to-plane information per registration point about the base's
        (x, y, yaw): sum of J^T J with J = (n_x, n_y, p_x n_y - p_y n_x) over the points whose
        neighbourhood in the scan is planar (normal n), divided by all registration points."""
        c = self.config
        k = c.normal_neighbours
        if len(source) == 0 or len(frame) < k:
            return np.zeros((3, 3))
        d, idx = tree.query(source, k=k, distance_upper_bound=c.normal_radius_m)
        full = np.isfinite(d).all(axis=1)
        if not full.any():
            return np.zeros((3, 3))
        nb = frame[idx[full]]
        centred = nb - nb.mean(axis=1, keepdims=True)
        w, v = np.linalg.eigh(np.einsum("mki,mkj->mij", centred, centred))
        planar = w[:, 0] < c.planarity * w[:, 1]
        R, t = self.T_base_lidar[:3, :3], self.T_base_lidar[:3, 3]
        p = source[full][planar] @ R.T + t
        n = v[planar, :, 0] @ R.T
        J = np.stack([n[:, 0], n[:, 1], p[:, 0] * n[:, 1] - p[:, 1] * n[:, 0]], axis=1)
        return J.T @ J / len(source)

    def _overlap(self, source: np.ndarray, D_lidar: np.ndarray) -> float:
        """The share of the registration points that land near the previous scan's points."""
        if self._prev_tree is None or len(source) == 0:
            return 0.0
        moved = source @ D_lidar[:3, :3].T + D_lidar[:3, 3]  # into the previous LiDAR frame
        d, _ = self._prev_tree.query(moved, distance_upper_bound=self.config.overlap_distance_m)
        return float(np.mean(np.isfinite(d)))

    def covariance(self, D: np.ndarray, information: np.ndarray | None = None, warm: bool = True) -> tuple[np.ndarray, float]:
        """The (dx, dy, dyaw) covariance of a base increment `D` (4x4), and how well the scan
        constrains it (the smallest eigenvalue of `information` relative to the reference;
        1 or more: fully). Nominal: a floor plus a part proportional to the motion; along a
        direction whose information per point is a fraction f < 1 of the reference the
        standard deviation is multiplied by f ** -inflation_power (up to `max_inflation`)."""
        c = self.config
        t = math.hypot(float(D[0, 3]), float(D[1, 3]))
        s_t = c.translation_std_m + c.translation_std_per_m * t
        s_yaw = c.yaw_std_rad + c.yaw_std_per_rad * abs(yaw_of(D)) + c.yaw_std_per_m * t
        if not warm:
            s_t, s_yaw = s_t * c.warmup_inflation, s_yaw * c.warmup_inflation
        S = np.diag([s_t, s_t, s_yaw])
        if information is None:
            return S @ S, math.nan
        scale = 1.0 / np.sqrt([c.reference_information, c.reference_information, c.reference_information_yaw_m2])
        lam, V = np.linalg.eigh(scale[:, None] * information * scale[None, :])
        f = np.clip(lam, 1e-12, 1.0) ** -c.inflation_power
        f = np.minimum(f, c.max_inflation)
        A = S @ V
        cov = A @ np.diag(f**2) @ A.T
        return 0.5 * (cov + cov.T), float(lam[0])
