"""Ego-motion fusion: an extended Kalman filter over wheel odometry, IMU, GNSS and (optionally)
LiDAR-odometry pose increments. Pure core: no Zenoh, no clock, no I/O; the same messages in
the same order give the same estimate.

State (ENU map frame, `shared.geodesy.EnuFrame`): ``[x, y, yaw, v, omega, gyro_bias]`` —
position (m), heading (rad, CCW from east, wrapped to (-pi, pi]), forward speed (m/s), yaw rate
(rad/s) and the z-gyro bias (rad/s). Three more entries hold a *clone* of ``(x, y, yaw)`` at the
last LiDAR-odometry stamp (stochastic cloning), so a body-frame pose increment from kiss-icp is
fused exactly as a relation between two poses instead of being turned into a velocity. Three
more hold the pose *marked* at a sweep handed to kiss-icp (`mark_pose`): its increment may then
come later, after newer IMU and wheel messages, and still relate the two poses it is about,
so the sweep's consumers need not wait for the registration (delayed fusion).

Why an EKF and not a smoother: the motion is a unicycle (the simulator's robot and a
differential-drive base alike), every measurement is a low-dimensional function of a 6-vector,
and consumers want the estimate *now* at sensor rate with a covariance. A 6(+3)-state EKF costs
microseconds per message and degrades in the way the issue asks for: drop GNSS and the filter
runs on odometry + IMU with a covariance that grows; drop odometry and GNSS + gyro carry it.

* **Predict** at every message time with the constant-(v, omega) unicycle (mid-point heading,
  sub-stepped to `max_predict_step_s`). Process noise: random walks on v, omega and the bias,
  plus a small position/heading term that grows with speed (the share of wheel-scale error that
  a white odometry noise cannot represent — it is what makes the covariance honest during a
  GNSS outage).
* **Wheel odometry** measures ``(v, omega)``; its noise includes a part proportional to the
  reading so a wheel-radius or track-width error of a few per cent is tolerated, not modelled.
* **IMU** z gyro measures ``omega + gyro_bias``; its orientation quaternion (when present and
  `use_imu_orientation`) measures yaw.
* **GNSS** fixes are converted to ENU with the frame given at construction and update
  ``(x, y)`` with ``R = diag(std_e^2, std_n^2)`` from the fix. NO_FIX fixes are skipped and
  counted. A fix whose squared Mahalanobis distance exceeds the chi-square quantile
  `gnss_gate_probability` (2 dof) is rejected and counted; after
  `gnss_reacquire_after` consecutive rejections the filter assumes it is itself wrong (e.g. a
  long outage let it drift further than its covariance says), inflates its position covariance
  to cover the innovation and takes the fix (counted as ``gnss_reacquired``).
* **Time**: each source's stamps must strictly increase; a stamp that does not, a non-finite
  one, one more than `max_gap_s` ahead of the filter, or one more than `max_lag_s` behind it is
  rejected and counted without touching the state. A message a little behind the filter time
  (another source got in first) is applied at the filter time; a GNSS position is shifted
  forward along the current velocity by its lag.
* **Initialisation**: from the first usable GNSS fix (position, with its std) and the latest
  IMU orientation (yaw) seen before it; without an orientation the yaw starts unknown and is
  taken from the first orientation to arrive or, failing that, from the GNSS track once the
  robot has moved `align_distance_m`. Or explicitly with `initialise(...)`.

`sources` lists the inputs that updated the filter within `sources_window_s` of the stamp
asked about (``"gnss"``, ``"imu"``, ``"lidar_odometry"``, ``"odometry"``), so a consumer sees
a GNSS dropout. `state_message(stamp)` gives a `shared.messages.EgoState`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from shared.angles import wrap_angle
from shared.geodesy import EnuFrame
from shared.messages import EgoState, FixQuality, GnssFix, Imu, Pose, Vec3, WheelOdometry

X, Y, YAW, V, W, B = range(6)
CX, CY, CYAW = 6, 7, 8  # the LiDAR-odometry clone of (x, y, yaw): where the next increment starts
MX, MY, MYAW = 9, 10, 11  # the pose marked at a sweep whose increment is still to come
N_STATE = 6
N_FULL = 12

SOURCES = ("gnss", "imu", "lidar_odometry", "odometry")
COUNTERS = (
    "gnss_used",
    "gnss_no_fix",
    "gnss_rejected",
    "gnss_reacquired",
    "imu_used",
    "odometry_used",
    "lidar_used",
    "lidar_rejected",
    "lidar_anchored",
    "bad_stamp",
    "stale",
    "bad_value",
)


def yaw_from_quaternion(q: tuple[float, float, float, float]) -> float | None:
    """Yaw of an (x, y, z, w) quaternion, or None if it is not a usable rotation."""
    qx, qy, qz, qw = (float(c) for c in q)
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not math.isfinite(norm) or norm < 0.5:
        return None
    qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def chi2_2dof(probability: float) -> float:
    """The chi-square quantile with 2 degrees of freedom (closed form: -2 ln(1 - p))."""
    return -2.0 * math.log(1.0 - probability)


def chi2_3dof(probability: float) -> float:
    """The chi-square quantile with 3 degrees of freedom (bisection on the closed-form CDF)."""
    def cdf(x: float) -> float:
        return math.erf(math.sqrt(x / 2.0)) - math.sqrt(2.0 * x / math.pi) * math.exp(-x / 2.0)

    lo, hi = 0.0, 200.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cdf(mid) < probability else (lo, mid)
    return 0.5 * (lo + hi)


@dataclass
class EgoConfig:
    # process noise (standard deviations per sqrt(second))
    accel_std: float = 1.0  # random walk on v, m/s^2
    angular_accel_std: float = 2.0  # random walk on omega, rad/s^2
    gyro_bias_walk_std: float = 0.001  # rad/s per sqrt(s)
    position_std: float = 0.01  # m per sqrt(s), at rest
    position_std_per_speed: float = 0.03  # m per sqrt(s) per m/s: unmodelled wheel-scale error
    yaw_std: float = 0.002  # rad per sqrt(s)
    max_predict_step_s: float = 0.05
    # measurement noise
    odometry_linear_std: float = 0.02  # m/s
    odometry_linear_scale_std: float = 0.02  # fraction of the reading
    odometry_angular_std: float = 0.01  # rad/s
    odometry_angular_scale_std: float = 0.03
    gyro_std: float = 0.005  # rad/s
    imu_yaw_std: float = 0.01  # rad
    use_imu_orientation: bool = True
    gnss_min_std: float = 0.01  # m: a floor under the receiver's own figure
    gnss_gate_probability: float = 0.999
    gnss_reacquire_after: int = 10  # consecutive gated-out fixes
    lidar_gate_probability: float = 0.9999
    # time
    max_lag_s: float = 0.1
    max_gap_s: float = 10.0
    sources_window_s: float = 1.0
    # initialisation
    initial_yaw_std: float = 0.1  # rad, when taken from an IMU orientation
    initial_v_std: float = 0.5
    initial_omega_std: float = 0.2
    initial_gyro_bias_std: float = 0.01
    align_distance_m: float = 2.0
    # what EgoState reports for z (the ground plane): pose z and its variance
    z: float = 0.0
    z_variance: float = 0.01


@dataclass
class _Pending:
    """What arrived before the filter had a position."""

    yaw: float | None = None
    v: float = 0.0
    omega: float = 0.0


@dataclass
class EgoEstimator:
    """The ego-motion EKF. Feed it messages in arrival order; read `state_message(stamp)`."""

    frame: EnuFrame
    config: EgoConfig = field(default_factory=EgoConfig)

    def __post_init__(self) -> None:
        self.counts: dict[str, int] = dict.fromkeys(COUNTERS, 0)
        self._gnss_gate = chi2_2dof(self.config.gnss_gate_probability)
        self._lidar_gate = chi2_3dof(self.config.lidar_gate_probability)
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget the estimate (counters are kept); the next GNSS fix re-initialises it."""
        self._s = np.zeros(N_FULL)
        self._P = np.eye(N_FULL)
        self._t: float | None = None
        self._last_stamp: dict[str, float] = {}
        self._last_used: dict[str, float] = {}
        self._pending = _Pending()
        self._yaw_known = False
        self._align_anchor: tuple[float, float] | None = None
        self._clone_stamp: float | None = None
        self._mark_stamp: float | None = None
        self._consecutive_gated = 0

    @property
    def initialised(self) -> bool:
        return self._t is not None

    @property
    def stamp(self) -> float | None:
        """The time the estimate describes."""
        return self._t

    @property
    def state(self) -> np.ndarray:
        """A copy of ``[x, y, yaw, v, omega, gyro_bias]``."""
        return self._s[:N_STATE].copy()

    @property
    def covariance(self) -> np.ndarray:
        """A copy of the 6x6 covariance of `state`."""
        return self._P[:N_STATE, :N_STATE].copy()

    @property
    def yaw_known(self) -> bool:
        return self._yaw_known

    def initialise(
        self,
        stamp: float,
        x: float,
        y: float,
        yaw: float,
        v: float = 0.0,
        omega: float = 0.0,
        gyro_bias: float = 0.0,
        covariance: np.ndarray | None = None,
    ) -> None:
        """Start from an explicit state (covariance 6x6; a default from the config if None)."""
        values = [stamp, x, y, yaw, v, omega, gyro_bias]
        if not all(math.isfinite(float(a)) for a in values):
            raise ValueError("initial state must be finite")
        c = self.config
        if covariance is None:
            covariance = np.diag(
                [0.1**2, 0.1**2, c.initial_yaw_std**2, c.initial_v_std**2,
                 c.initial_omega_std**2, c.initial_gyro_bias_std**2]
            )
        covariance = np.asarray(covariance, dtype=float)
        if covariance.shape != (N_STATE, N_STATE) or not np.all(np.isfinite(covariance)):
            raise ValueError("initial covariance must be a finite 6x6 matrix")
        self._start(float(stamp), [x, y, wrap_angle(float(yaw)), v, omega, gyro_bias], covariance)
        self._yaw_known = True

    def _start(self, stamp: float, s6: list[float], P6: np.ndarray) -> None:
        self._s = np.zeros(N_FULL)
        self._s[:N_STATE] = np.asarray(s6, dtype=float)
        self._P = np.eye(N_FULL)
        self._P[:N_STATE, :N_STATE] = 0.5 * (P6 + P6.T)
        self._t = stamp
        self._clone_stamp = None
        self._mark_stamp = None
        self._consecutive_gated = 0

    # ------------------------------------------------------------------ time

    def _accept_stamp(self, source: str, stamp: float) -> float | None:
        """The lag (>= 0) to apply a message from `source` at, or None if its stamp is refused.
        Predicts the filter forward when the stamp is ahead of it."""
        stamp = float(stamp)
        last = self._last_stamp.get(source)
        if not math.isfinite(stamp) or (last is not None and stamp <= last):
            self.counts["bad_stamp"] += 1
            return None
        if self._t is not None:
            if stamp - self._t > self.config.max_gap_s:
                self.counts["bad_stamp"] += 1
                return None
            if stamp < self._t - self.config.max_lag_s:
                self.counts["stale"] += 1
                return None
        self._last_stamp[source] = stamp
        if self._t is None:
            return 0.0
        if stamp > self._t:
            self._predict(stamp - self._t)
            self._t = stamp
            return 0.0
        return self._t - stamp

    def _predict(self, dt: float) -> None:
        steps = max(1, math.ceil(dt / self.config.max_predict_step_s))
        h = dt / steps
        for _ in range(steps):
            self._predict_step(h)

    def _predict_step(self, h: float) -> None:
        c = self.config
        s = self._s
        yaw, v, w = s[YAW], s[V], s[W]
        heading = yaw + 0.5 * w * h
        ch, sh = math.cos(heading), math.sin(heading)
        s[X] += v * h * ch
        s[Y] += v * h * sh
        s[YAW] = wrap_angle(yaw + w * h)
        F = np.eye(N_FULL)
        F[X, YAW] = -v * h * sh
        F[X, V] = h * ch
        F[X, W] = -0.5 * v * h * h * sh
        F[Y, YAW] = v * h * ch
        F[Y, V] = h * sh
        F[Y, W] = 0.5 * v * h * h * ch
        F[YAW, W] = h
        pos = (c.position_std + c.position_std_per_speed * abs(v)) ** 2
        q = np.zeros(N_FULL)
        q[X] = q[Y] = pos * h
        q[YAW] = c.yaw_std**2 * h
        q[V] = c.accel_std**2 * h
        q[W] = c.angular_accel_std**2 * h
        q[B] = c.gyro_bias_walk_std**2 * h
        self._P = F @ self._P @ F.T + np.diag(q)

    # ------------------------------------------------------------------ the update

    def _update(
        self, innovation: np.ndarray, H: np.ndarray, R: np.ndarray, gate: float | None = None
    ) -> tuple[bool, float]:
        P = self._P
        PHt = P @ H.T
        S = H @ PHt + R
        try:
            S_inv = np.linalg.inv(S)
        except np.linalg.LinAlgError:
            return False, math.inf
        d2 = float(innovation @ S_inv @ innovation)
        if not math.isfinite(d2) or (gate is not None and d2 > gate):
            return False, d2
        K = PHt @ S_inv
        self._s += K @ innovation
        for yaw in (YAW, CYAW, MYAW):
            self._s[yaw] = wrap_angle(self._s[yaw])
        IKH = np.eye(N_FULL) - K @ H
        P = IKH @ P @ IKH.T + K @ R @ K.T  # Joseph form: stays symmetric positive definite
        self._P = 0.5 * (P + P.T)
        return True, d2

    def _used(self, source: str, stamp: float) -> None:
        self._last_used[source] = max(stamp, self._last_used.get(source, -math.inf))

    # ------------------------------------------------------------------ inputs

    def update_odometry(self, msg: WheelOdometry) -> bool:
        """Fuse a wheel-odometry reading (forward speed, yaw rate). True if it was used."""
        v, w = float(msg.linear), float(msg.angular)
        if not (math.isfinite(v) and math.isfinite(w)):
            self.counts["bad_value"] += 1
            return False
        if self._accept_stamp("odometry", msg.stamp) is None:
            return False
        if self._t is None:
            self._pending.v, self._pending.omega = v, w
            return False
        c = self.config
        H = np.zeros((2, N_FULL))
        H[0, V] = H[1, W] = 1.0
        R = np.diag([
            c.odometry_linear_std**2 + (c.odometry_linear_scale_std * v) ** 2,
            c.odometry_angular_std**2 + (c.odometry_angular_scale_std * w) ** 2,
        ])
        ok, _ = self._update(np.array([v - self._s[V], w - self._s[W]]), H, R)
        if ok:
            self.counts["odometry_used"] += 1
            self._used("odometry", self._t)
        return ok

    def update_imu(self, msg: Imu) -> bool:
        """Fuse the z gyro (with its bias state) and, when present, the orientation's yaw."""
        wz = float(msg.angular_velocity.z)
        yaw_meas = None
        if msg.orientation is not None and self.config.use_imu_orientation:
            yaw_meas = yaw_from_quaternion(msg.orientation)
        if not math.isfinite(wz) or (msg.orientation is not None and yaw_meas is None
                                     and self.config.use_imu_orientation):
            self.counts["bad_value"] += 1
            return False
        if self._accept_stamp("imu", msg.stamp) is None:
            return False
        if self._t is None:
            if yaw_meas is not None:
                self._pending.yaw = yaw_meas
            return False
        c = self.config
        if yaw_meas is not None and not self._yaw_known:
            self._set_yaw(yaw_meas, c.imu_yaw_std)
            yaw_meas = None
        H = np.zeros((1, N_FULL))
        H[0, W] = H[0, B] = 1.0
        ok, _ = self._update(np.array([wz - self._s[W] - self._s[B]]), H, np.array([[c.gyro_std**2]]))
        if yaw_meas is not None:
            H = np.zeros((1, N_FULL))
            H[0, YAW] = 1.0
            innovation = np.array([wrap_angle(yaw_meas - self._s[YAW])])
            ok_yaw, _ = self._update(innovation, H, np.array([[c.imu_yaw_std**2]]))
            ok = ok or ok_yaw
        if ok:
            self.counts["imu_used"] += 1
            self._used("imu", self._t)
        return ok

    def update_gnss(self, fix: GnssFix) -> bool:
        """Fuse a GNSS fix's horizontal position. NO_FIX and gated-out fixes are counted."""
        if fix.quality == FixQuality.NO_FIX:
            self.counts["gnss_no_fix"] += 1
            return False
        std_e, std_n = float(fix.std_enu[0]), float(fix.std_enu[1])
        lat, lon = float(fix.lat), float(fix.lon)
        if not all(math.isfinite(a) for a in (std_e, std_n, lat, lon)) or std_e <= 0 or std_n <= 0:
            self.counts["bad_value"] += 1
            return False
        lag = self._accept_stamp("gnss", fix.stamp)
        if lag is None:
            return False
        e, n, _ = self.frame.to_enu(lat, lon, 0.0)
        e, n = float(e), float(n)
        c = self.config
        std_e, std_n = max(std_e, c.gnss_min_std), max(std_n, c.gnss_min_std)
        if self._t is None:
            self._initialise_from_fix(float(fix.stamp), e, n, std_e, std_n)
            self.counts["gnss_used"] += 1
            self._used("gnss", self._t)
            return True
        if lag > 0.0:  # the fix describes a moment a little before the filter time
            e += self._s[V] * lag * math.cos(self._s[YAW])
            n += self._s[V] * lag * math.sin(self._s[YAW])
        H = np.zeros((2, N_FULL))
        H[0, X] = H[1, Y] = 1.0
        R = np.diag([std_e**2, std_n**2])
        innovation = np.array([e - self._s[X], n - self._s[Y]])
        if not self._yaw_known:
            self._align_yaw_from_track(e, n)
        ok, _ = self._update(innovation, H, R, gate=self._gnss_gate)
        if not ok:
            self._consecutive_gated += 1
            if self._consecutive_gated < c.gnss_reacquire_after:
                self.counts["gnss_rejected"] += 1
                return False
            # the filter, not the receiver, is more likely wrong: widen it to cover the fix
            self.counts["gnss_reacquired"] += 1
            self._P[:2, :2] += np.outer(innovation, innovation) + R
            self._P = 0.5 * (self._P + self._P.T)
            ok, _ = self._update(innovation, H, R)
            if not ok:
                return False
        self._consecutive_gated = 0
        self.counts["gnss_used"] += 1
        self._used("gnss", self._t)
        return True

    def mark_pose(self, stamp: float) -> bool:
        """Keep the pose at `stamp` (a sweep's, handed to LiDAR odometry) for an increment that
        ends there and arrives later (`update_relative_pose` with this stamp). One pose is kept:
        a new mark replaces one whose increment never came. False if the filter has no
        position yet or the stamp is refused (as any source's)."""
        if self._t is None or self._accept_stamp("lidar_mark", stamp) is None:
            return False
        self._copy_pose((X, Y, YAW), (MX, MY, MYAW))
        self._mark_stamp = float(stamp)
        return True

    def anchor_pose(self) -> tuple[float, float, float, float] | None:
        """``(stamp, x, y, yaw)`` of the pose the latest increment ended at (the anchor of the
        next), with what that increment taught; None before any."""
        if self._clone_stamp is None:
            return None
        return self._clone_stamp, float(self._s[CX]), float(self._s[CY]), float(self._s[CYAW])

    def update_relative_pose(
        self,
        stamp: float,
        dx: float,
        dy: float,
        dyaw: float,
        cov: np.ndarray,
        stamp_from: float | None = None,
    ) -> bool:
        """Fuse a LiDAR-odometry increment: the pose at `stamp` in the body frame of the pose at
        the previous call's stamp (or at `stamp_from`, which must be that stamp). `cov` is its
        3x3 covariance of (dx, dy, dyaw). `stamp` is now (the filter is predicted to it) or the
        stamp of the pose marked with `mark_pose` (the increment arrived after newer messages).
        The first call, or one whose `stamp_from` does not match, only anchors the next
        increment (counted as ``lidar_anchored``)."""
        cov = np.asarray(cov, dtype=float)
        z = (float(dx), float(dy), float(dyaw))
        if cov.shape != (3, 3) or not np.all(np.isfinite(cov)) or not all(map(math.isfinite, z)):
            self.counts["bad_value"] += 1
            return False
        marked = self._mark_stamp is not None and abs(float(stamp) - self._mark_stamp) <= 1e-6
        last = self._last_stamp.get("lidar_odometry")
        if marked and self._t is not None and (last is None or stamp > last):
            self._last_stamp["lidar_odometry"] = float(stamp)
            to = (MX, MY, MYAW)
        elif self._accept_stamp("lidar_odometry", stamp) is None or self._t is None:
            return False
        else:
            to = (X, Y, YAW)
        self._mark_stamp = None
        anchored = self._clone_stamp is not None and (
            stamp_from is None or abs(float(stamp_from) - self._clone_stamp) <= 1e-6
        )
        ok = False
        if not anchored:
            self.counts["lidar_anchored"] += 1
        else:
            s = self._s
            tx, ty, tyaw = to
            ddx, ddy = s[tx] - s[CX], s[ty] - s[CY]
            cc, sc = math.cos(s[CYAW]), math.sin(s[CYAW])
            bx, by = cc * ddx + sc * ddy, -sc * ddx + cc * ddy
            H = np.zeros((3, N_FULL))
            H[0, tx], H[0, ty], H[0, CX], H[0, CY], H[0, CYAW] = cc, sc, -cc, -sc, by
            H[1, tx], H[1, ty], H[1, CX], H[1, CY], H[1, CYAW] = -sc, cc, sc, -cc, -bx
            H[2, tyaw], H[2, CYAW] = 1.0, -1.0
            innovation = np.array([z[0] - bx, z[1] - by, wrap_angle(z[2] - (s[tyaw] - s[CYAW]))])
            ok, _ = self._update(innovation, H, 0.5 * (cov + cov.T), gate=self._lidar_gate)
            if ok:
                self.counts["lidar_used"] += 1
                self._used("lidar_odometry", self._t)
            else:
                self.counts["lidar_rejected"] += 1
        self._copy_pose(to, (CX, CY, CYAW))
        self._clone_stamp = float(stamp)
        return ok

    # ------------------------------------------------------------------ helpers

    def _copy_pose(self, source: tuple[int, int, int], target: tuple[int, int, int]) -> None:
        """Make the entries `target` a copy of the pose at `source` (state and covariance: the
        copy is fully correlated with its original, as a clone must be)."""
        src, dst = list(source), list(target)
        self._s[dst] = self._s[src]
        self._P[dst, :] = self._P[src, :]
        self._P[:, dst] = self._P[:, src]

    def _initialise_from_fix(self, stamp: float, e: float, n: float, std_e: float, std_n: float) -> None:
        c = self.config
        p = self._pending
        known = p.yaw is not None
        yaw_std = c.initial_yaw_std if known else math.pi
        P6 = np.diag([std_e**2, std_n**2, yaw_std**2, c.initial_v_std**2,
                      c.initial_omega_std**2, c.initial_gyro_bias_std**2])
        self._start(stamp, [e, n, p.yaw if known else 0.0, p.v, p.omega, 0.0], P6)
        self._yaw_known = known
        self._align_anchor = None if known else (e, n)

    def _set_yaw(self, yaw: float, std: float) -> None:
        """Take a heading from outside once the filter had none (decorrelated from the rest)."""
        self._s[YAW] = wrap_angle(yaw)
        self._P[YAW, :] = 0.0
        self._P[:, YAW] = 0.0
        self._P[YAW, YAW] = std**2
        self._yaw_known = True
        self._align_anchor = None

    def _align_yaw_from_track(self, e: float, n: float) -> None:
        if self._align_anchor is None:
            self._align_anchor = (e, n)
            return
        de, dn = e - self._align_anchor[0], n - self._align_anchor[1]
        if math.hypot(de, dn) >= self.config.align_distance_m and self._s[V] > 0.1:
            self._set_yaw(math.atan2(dn, de), 0.1)

    # ------------------------------------------------------------------ output

    def sources(self, stamp: float | None = None) -> list[str]:
        """The inputs that updated the estimate within `sources_window_s` before `stamp`."""
        t = self._t if stamp is None else float(stamp)
        if t is None:
            return []
        window = self.config.sources_window_s
        return [s for s in SOURCES if t - window <= self._last_used.get(s, -math.inf) <= t + window]

    def state_message(self, stamp: float) -> EgoState:
        """The estimate at `stamp` as an EgoState: extrapolated (not stored) if `stamp` is ahead
        of the filter, the current estimate otherwise."""
        if self._t is None:
            raise RuntimeError("the ego estimator has no position yet (no GNSS fix, no initialise)")
        stamp = float(stamp)
        s, P = self._s, self._P
        if math.isfinite(stamp) and self._t < stamp <= self._t + self.config.max_gap_s:
            saved = (self._s.copy(), self._P.copy())
            self._predict(stamp - self._t)
            s, P = self._s, self._P
            self._s, self._P = saved
        x, y, yaw, v, w = (float(a) for a in s[:5])
        lat, lon, _ = self.frame.to_wgs84(x, y, self.config.z)
        cov = np.zeros((4, 4))
        idx = [X, Y, YAW]
        cov[np.ix_([0, 1, 3], [0, 1, 3])] = P[np.ix_(idx, idx)]
        cov[2, 2] = self.config.z_variance
        return EgoState(
            stamp=stamp,
            pose=Pose(x=x, y=y, z=self.config.z, yaw=yaw),
            velocity=Vec3(x=v * math.cos(yaw), y=v * math.sin(yaw), z=0.0),
            yaw_rate=w,
            lat=float(lat),
            lon=float(lon),
            covariance=cov,
            sources=self.sources(stamp),
        )
