"""The ego-motion EKF on the simulator's own sensor models: a robot driving curves for 60 s,
RTK GNSS at 10 Hz, IMU and wheel odometry at 50 Hz, a forced 10 s GNSS outage and one outlier."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from services.perception.ego import EgoConfig, EgoEstimator, wrap_angle
from services.sim.robot import RobotState, Unicycle
from services.sim.sensors.inertial import (
    GnssConfig,
    GnssModel,
    ImuConfig,
    ImuModel,
    OdometryConfig,
    OdometryModel,
)
from shared.geodesy import EnuFrame
from shared.messages import FixQuality, GnssFix, Imu, Vec3, WheelOdometry

FRAME = EnuFrame(60.1699, 24.9384)
DT = 0.02
GNSS_EVERY = 5
OUTAGE = (25.0, 35.0)
OUTLIER_AT = 45.0


def to_wgs84(x, y, z):
    return tuple(float(a) for a in FRAME.to_wgs84(x, y, z))


def command(t: float) -> tuple[float, float]:
    return 1.2, 0.3 * math.sin(0.15 * t) + 0.1


@dataclass
class Run:
    t: list[float] = field(default_factory=list)
    err: list[float] = field(default_factory=list)
    yaw_err: list[float] = field(default_factory=list)
    sigma: list[float] = field(default_factory=list)
    sources: list[list[str]] = field(default_factory=list)
    ego: EgoEstimator | None = None

    def at(self, t: float) -> int:
        return int(np.argmin(np.abs(np.asarray(self.t) - t)))

    def window(self, t0: float, t1: float) -> np.ndarray:
        t = np.asarray(self.t)
        return (t >= t0) & (t < t1)


def simulate(
    seed: int = 3,  # this robot's wheels read 2 % long: 0.24 m over a 10 s outage
    duration: float = 60.0,
    outage: tuple[float, float] | None = OUTAGE,
    outlier_at: float | None = OUTLIER_AT,
    odometry: bool = True,
    lidar_every: int | None = None,
    lidar_late: int = 0,
    config: EgoConfig | None = None,
    odometry_config: OdometryConfig | None = None,
) -> Run:
    rng = np.random.default_rng(seed)
    robot = Unicycle()
    state = RobotState(x=5.0, y=-3.0, yaw=0.4)
    gnss = GnssModel(GnssConfig(), to_wgs84)
    imu = ImuModel(ImuConfig())
    odo = OdometryModel.for_robot(odometry_config or OdometryConfig(), rng)
    ego = EgoEstimator(FRAME, config or EgoConfig())
    run = Run(ego=ego)
    lidar_prev = (state.x, state.y, state.yaw)
    waiting: list[tuple[int, tuple]] = []  # increments to fuse `lidar_late` ticks after their sweep
    for tick in range(1, int(round(duration / DT)) + 1):
        stamp = tick * DT
        previous = state
        state = robot.step(state, *command(stamp), DT)
        if tick % GNSS_EVERY == 0:
            fix = gnss.measure(stamp, state.x, state.y, 0.0, rng)
            if outage is not None and outage[0] <= stamp < outage[1]:
                fix = fix.model_copy(update={"quality": FixQuality.NO_FIX, "std_enu": (1e3, 1e3, 1e3)})
            if outlier_at is not None and abs(stamp - outlier_at) < DT / 2:
                lat, lon, _ = to_wgs84(state.x + 20.0, state.y, 0.0)
                fix = fix.model_copy(update={"lat": lat, "lon": lon})
            ego.update_gnss(fix)
        accel = (state.v - previous.v) / DT
        ego.update_imu(imu.measure(stamp, state.yaw, state.v, state.omega, accel, DT, rng))
        if odometry:
            ego.update_odometry(odo.measure(stamp, state.v, state.omega, rng))
        if lidar_every and tick % lidar_every == 0:
            px, py, pyaw = lidar_prev
            c, s = math.cos(pyaw), math.sin(pyaw)
            dx, dy = state.x - px, state.y - py
            z = np.array([c * dx + s * dy, -s * dx + c * dy, wrap_angle(state.yaw - pyaw)])
            z += rng.normal(0.0, [0.003, 0.003, 0.0005])  # kiss-icp: mm per 12 cm step
            if lidar_late:
                ego.mark_pose(stamp)  # the sweep goes to the worker; its increment comes later
            waiting.append((tick + lidar_late, (stamp, *z, np.diag([0.003**2, 0.003**2, 0.0005**2]))))
            lidar_prev = (state.x, state.y, state.yaw)
        while waiting and waiting[0][0] <= tick:  # after this tick's IMU and wheel messages
            ego.update_relative_pose(*waiting.pop(0)[1])
        if ego.initialised and tick % GNSS_EVERY == 0:  # record at 10 Hz
            msg = ego.state_message(stamp)
            run.t.append(stamp)
            run.err.append(math.hypot(msg.pose.x - state.x, msg.pose.y - state.y))
            run.yaw_err.append(abs(wrap_angle(msg.pose.yaw - state.yaw)))
            run.sigma.append(math.sqrt(msg.covariance[0, 0] + msg.covariance[1, 1]))
            run.sources.append(msg.sources)
    return run


@pytest.fixture(scope="module")
def drive() -> Run:
    return simulate()


def test_rtk_position_and_yaw_accuracy(drive):
    err, yaw_err = np.asarray(drive.err), np.asarray(drive.yaw_err)
    good = drive.window(2.0, OUTAGE[0]) | drive.window(OUTAGE[1] + 3.0, 60.1)
    rmse = float(np.sqrt(np.mean(err[good] ** 2)))
    assert rmse < 0.15, rmse
    assert float(np.max(yaw_err[drive.window(1.0, 60.1)])) < 0.05
    assert float(np.sqrt(np.mean(yaw_err[good] ** 2))) < 0.02


def test_gnss_outage_stays_bounded_grows_covariance_and_reconverges(drive):
    err, sigma = np.asarray(drive.err), np.asarray(drive.sigma)
    before, end = drive.at(OUTAGE[0] - 0.1), drive.at(OUTAGE[1] - 0.1)
    assert float(np.max(err[drive.window(*OUTAGE)])) < 1.5
    assert sigma[end] > 3.0 * sigma[before]
    assert np.all(np.diff(sigma[drive.window(OUTAGE[0] + 0.1, OUTAGE[1] - 0.1)]) > -1e-9)
    assert float(np.max(err[drive.window(OUTAGE[1] + 3.0, OUTLIER_AT - 1.0)])) < 0.15
    assert drive.ego.counts["gnss_no_fix"] == 100
    assert drive.ego.counts["gnss_reacquired"] == 0


def test_sources_drop_gnss_during_the_outage(drive):
    assert drive.sources[drive.at(20.0)] == ["gnss", "imu", "odometry"]
    assert drive.sources[drive.at(30.0)] == ["imu", "odometry"]
    assert drive.sources[drive.at(OUTAGE[1] + 0.5)] == ["gnss", "imu", "odometry"]


def test_outlier_fix_is_gated_and_counted(drive):
    err = np.asarray(drive.err)
    assert drive.ego.counts["gnss_rejected"] == 1
    assert float(np.max(err[drive.window(OUTLIER_AT - 0.5, OUTLIER_AT + 2.0)])) < 0.15


def test_gnss_and_imu_carry_it_without_odometry():
    run = simulate(seed=3, duration=12.0, outage=None, outlier_at=None, odometry=False)
    err = np.asarray(run.err)[run.window(3.0, 12.1)]
    assert float(np.sqrt(np.mean(err**2))) < 0.15
    assert run.sources[-1] == ["gnss", "imu"]


def test_lidar_increments_reduce_drift_in_an_outage():
    outage = (4.0, 15.0)
    worn = OdometryConfig(scale_error_std=0.05, yaw_rate_scale_error_std=0.05)
    plain = simulate(seed=5, duration=15.0, outage=outage, outlier_at=None, odometry_config=worn)
    lidar = simulate(
        seed=5, duration=15.0, outage=outage, outlier_at=None, lidar_every=5, odometry_config=worn
    )
    assert lidar.ego.counts["lidar_used"] > 140 and lidar.ego.counts["lidar_rejected"] == 0
    end, during = plain.at(outage[1] - 0.1), plain.window(*outage)
    worst_plain = float(np.max(np.asarray(plain.err)[during]))
    assert worst_plain > 0.2  # worn wheels alone drift (4 % short here)
    assert float(np.max(np.asarray(lidar.err)[during])) < 0.4 * worst_plain
    assert lidar.sigma[end] < plain.sigma[end]
    assert lidar.sources[end] == ["imu", "lidar_odometry", "odometry"]


def test_an_increment_fused_after_newer_messages_relates_the_poses_it_measured():
    # the sweep's pose is marked when it goes to kiss-icp; the increment comes three IMU and
    # wheel messages later (60 ms) and is fused against that pose, not against "now"
    outage = (4.0, 15.0)
    worn = OdometryConfig(scale_error_std=0.05, yaw_rate_scale_error_std=0.05)
    kw = dict(seed=5, duration=15.0, outage=outage, outlier_at=None, lidar_every=5, odometry_config=worn)
    now, late = simulate(**kw), simulate(**kw, lidar_late=3)
    # the last sweep's increment would come after the drive's end
    assert late.ego.counts["lidar_used"] == now.ego.counts["lidar_used"] - 1 > 140
    assert late.ego.counts["lidar_rejected"] == 0
    gap = np.abs(np.asarray(late.err) - np.asarray(now.err))
    # the same estimate but for the 60 ms it lacks the newest increment: 3 mm apart on average
    assert float(np.max(gap)) < 0.02 and float(np.mean(gap)) < 0.005
    during = now.window(*outage)
    assert float(np.max(np.asarray(late.err)[during])) < 0.12
    assert late.sources[now.at(outage[1] - 0.1)] == ["imu", "lidar_odometry", "odometry"]
    assert late.ego.anchor_pose()[0] == pytest.approx(14.9)


def test_a_marked_pose_without_its_increment_is_replaced_by_the_next():
    ego = EgoEstimator(FRAME)
    ego.initialise(0.0, 0.0, 0.0, 0.0, v=1.0)
    cov = np.diag([1e-6, 1e-6, 1e-8])
    assert ego.mark_pose(0.1)
    assert ego.update_relative_pose(0.1, 0.0, 0.0, 0.0, cov) is False  # the first one anchors
    assert ego.counts["lidar_anchored"] == 1 and ego.anchor_pose()[0] == pytest.approx(0.1)
    assert ego.mark_pose(0.3)  # its registration failed: no increment for 0.3
    assert ego.mark_pose(0.5)
    ego.update_odometry(WheelOdometry(stamp=0.55, linear=1.0, angular=0.0))
    # 0.1 -> 0.5 at 1 m/s, fused after a newer message: the marked pose at 0.5 is what it is about
    assert ego.update_relative_pose(0.5, 0.4, 0.0, 0.0, cov, stamp_from=0.1) is True
    assert ego.counts["lidar_used"] == 1
    assert ego.anchor_pose()[1] == pytest.approx(0.5, abs=0.01)
    # a stamp neither marked nor now (nor just behind it) is refused as any stale message
    assert ego.update_relative_pose(0.2, 0.1, 0.0, 0.0, cov) is False


def _quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def _fix(stamp: float, x: float, y: float, std: float = 0.05) -> GnssFix:
    lat, lon, _ = to_wgs84(x, y, 0.0)
    return GnssFix(stamp=stamp, lat=lat, lon=lon, quality=FixQuality.RTK_FIXED, std_enu=(std, std, 0.1))


def test_initialises_from_first_fix_and_imu_orientation():
    ego = EgoEstimator(FRAME)
    assert not ego.initialised and ego.sources() == []
    with pytest.raises(RuntimeError):
        ego.state_message(0.0)
    ego.update_gnss(GnssFix(stamp=0.05, lat=0.0, lon=0.0, quality=FixQuality.NO_FIX))
    assert ego.update_imu(Imu(stamp=0.1, angular_velocity=Vec3(z=0.0), orientation=_quat(1.0))) is False
    assert ego.update_odometry(WheelOdometry(stamp=0.1, linear=0.5)) is False
    assert ego.update_gnss(_fix(0.1, 12.0, -4.0))
    msg = ego.state_message(0.1)
    assert msg.pose.x == pytest.approx(12.0, abs=1e-6) and msg.pose.y == pytest.approx(-4.0, abs=1e-6)
    assert msg.pose.yaw == pytest.approx(1.0) and ego.state[3] == pytest.approx(0.5)
    assert msg.velocity.x == pytest.approx(0.5 * math.cos(1.0))
    assert msg.velocity.y == pytest.approx(0.5 * math.sin(1.0))
    lat, lon, _ = to_wgs84(12.0, -4.0, 0.0)
    assert msg.lat == pytest.approx(lat, abs=1e-9) and msg.lon == pytest.approx(lon, abs=1e-9)
    assert msg.covariance.shape == (4, 4) and np.allclose(msg.covariance, msg.covariance.T)
    assert msg.covariance[2, 2] == pytest.approx(EgoConfig().z_variance)
    assert msg.covariance[0, 0] == pytest.approx(0.05**2)
    assert msg.sources == ["gnss"] and ego.counts["gnss_no_fix"] == 1
    # extrapolation does not change the stored estimate
    ahead = ego.state_message(1.1)
    assert ahead.pose.x == pytest.approx(12.0 + 0.5 * math.cos(1.0), abs=1e-6)
    assert ego.stamp == pytest.approx(0.1) and ego.state[0] == pytest.approx(12.0, abs=1e-6)


def test_yaw_aligns_from_the_gnss_track_without_orientation():
    ego = EgoEstimator(FRAME, EgoConfig(use_imu_orientation=False))
    yaw = -2.0
    for k in range(1, 100):
        t = k * 0.1
        ego.update_odometry(WheelOdometry(stamp=t, linear=1.0))
        ego.update_imu(Imu(stamp=t, orientation=_quat(0.3)))  # ignored by configuration
        ego.update_gnss(_fix(t, t * math.cos(yaw), t * math.sin(yaw)))
    assert ego.yaw_known
    assert abs(wrap_angle(ego.state[2] - yaw)) < 0.03
    assert math.hypot(ego.state[0] - 9.9 * math.cos(yaw), ego.state[1] - 9.9 * math.sin(yaw)) < 0.1


def test_bad_stamps_and_values_leave_the_state_alone():
    ego = EgoEstimator(FRAME)
    ego.initialise(1.0, 0.0, 0.0, 0.0, v=1.0)
    ego.update_imu(Imu(stamp=1.02, angular_velocity=Vec3(z=0.0), orientation=_quat(0.0)))
    ego.update_odometry(WheelOdometry(stamp=1.02, linear=1.0))
    s, P, t = ego.state, ego.covariance, ego.stamp
    bad = [
        ego.update_imu(Imu(stamp=1.02, orientation=_quat(0.0))),  # repeated
        ego.update_imu(Imu(stamp=0.5, orientation=_quat(0.0))),  # backwards
        ego.update_odometry(WheelOdometry(stamp=math.nan, linear=1.0)),
        ego.update_odometry(WheelOdometry(stamp=1e9, linear=1.0)),  # far future
        ego.update_odometry(WheelOdometry(stamp=1.04, linear=math.inf)),
        ego.update_gnss(_fix(0.5, 0.0, 0.0)),  # stale
        ego.update_gnss(_fix(1.04, 0.0, 0.0, std=math.nan)),
        ego.update_imu(Imu(stamp=1.04, orientation=(0.0, 0.0, 0.0, 0.0))),
        ego.update_relative_pose(1.04, 0.0, 0.0, 0.0, np.eye(2)),
    ]
    assert not any(bad)
    np.testing.assert_array_equal(ego.state, s)
    np.testing.assert_array_equal(ego.covariance, P)
    assert ego.stamp == t
    assert ego.counts["bad_stamp"] == 4 and ego.counts["stale"] == 1 and ego.counts["bad_value"] == 4
    # and it carries on normally
    assert ego.update_odometry(WheelOdometry(stamp=1.04, linear=1.0))
    assert ego.state[0] == pytest.approx(0.04, abs=0.01)


def test_deterministic():
    a = simulate(seed=11, duration=3.0)
    b = simulate(seed=11, duration=3.0)
    assert a.err == b.err and a.ego.counts == b.ego.counts


def test_a_filter_that_is_wrong_reacquires_gnss():
    ego = EgoEstimator(FRAME, EgoConfig(gnss_reacquire_after=5))
    ego.initialise(0.0, 5.0, 0.0, 0.0, covariance=np.diag([1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-6]))
    for k in range(1, 8):
        t = 0.1 * k
        ego.update_imu(Imu(stamp=t, orientation=_quat(0.0)))
        ego.update_gnss(_fix(t, 0.0, 0.0))
    assert ego.counts["gnss_rejected"] == 4 and ego.counts["gnss_reacquired"] == 1
    assert math.hypot(*ego.state[:2]) < 0.1
