"""LiDAR odometry (kiss-icp) on the simulator's own LiDAR: increments against truth, fused into
the ego EKF with GNSS cut off, the failure paths, and (slow) a 500 m walk through Helsinki."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pytest
from scipy.spatial import cKDTree

from services.perception.ego import EgoEstimator
from services.perception.lidar_odometry import (
    LidarOdometry,
    LidarOdometryConfig,
    OdometryIncrement,
)
from services.sim.agents import CrowdConfig
from services.sim.autopilot import follow as autopilot_follow
from services.sim.autopilot import long_route, start_state
from services.sim.core import Simulation, SimulationConfig
from services.sim.scene import transform
from services.sim.sensors.lidar import LidarConfig
from shared.angles import wrap_angle
from shared.world import load_world
from tests import campus as campus_module
from tests.campus import CAMPUS

# east along the campus walk, a left turn at B, north towards C (see tests/services/sim/conftest.py)
CAMPUS_ROUTE = [(10.0, -20.0), (40.0, -20.0), (40.0, 30.0)]


def follow(sim, route, max_steps=None):
    return autopilot_follow(sim, route, speed=1.2, lookahead_m=2.0, max_steps=max_steps)


def drive_route(sim, length_m: float):
    """A route of `length_m` along the largest walking component from where the robot is."""
    walk = sim.world.walk_network.largest_component()
    route = long_route(walk, (sim.state.x, sim.state.y), length_m, np.random.default_rng(0))
    sim.reset_robot(start_state(route))
    yield from follow(sim, route)
CAMPUS_STEPS = 300  # 30 s at 10 Hz: 35 m with the 90° turn
GNSS_UNTIL = 3.0  # s: the EKF gets GNSS only this long, then odometry + IMU (+ LiDAR)


def planar(pose) -> np.ndarray:
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    return np.array([[c, -s, pose.x], [s, c, pose.y], [0.0, 0.0, 1.0]])


def se2(dx: float, dy: float, dyaw: float) -> np.ndarray:
    c, s = math.cos(dyaw), math.sin(dyaw)
    return np.array([[c, -s, dx], [s, c, dy], [0.0, 0.0, 1.0]])


def increment_error(inc: OdometryIncrement, truth: dict[float, np.ndarray]) -> np.ndarray:
    """(dx, dy, dyaw) of the increment minus the true one between the same stamps."""
    D = np.linalg.inv(truth[inc.stamp_from]) @ truth[inc.stamp]
    return np.array([inc.dx - D[0, 2], inc.dy - D[1, 2], wrap_angle(inc.dyaw - math.atan2(D[1, 0], D[0, 0]))])


@dataclass
class Drive:
    """What a drive recorded: the sensor messages, the truth, and the odometry's output."""

    outputs: list = field(default_factory=list)  # (stamp, messages)
    truth: dict[float, np.ndarray] = field(default_factory=dict)
    increments: list[OdometryIncrement] = field(default_factory=list)
    register_s: list[float] = field(default_factory=list)
    distance: float = 0.0
    distance_after: dict[float, float] = field(default_factory=dict)  # stamp → metres driven by then
    odometry: LidarOdometry | None = None
    frame: object = None

    def dead_reckoned(self) -> np.ndarray:
        """The first true pose composed with every increment."""
        pose = self.truth[min(self.truth)].copy()
        for inc in self.increments:
            pose = pose @ se2(inc.dx, inc.dy, inc.dyaw)
        return pose

    def final_error(self) -> tuple[float, float]:
        est, true = self.dead_reckoned(), self.truth[max(self.truth)]
        return (float(math.hypot(*(est[:2, 2] - true[:2, 2]))),
                float(wrap_angle(math.atan2(est[1, 0], est[0, 0]) - math.atan2(true[1, 0], true[0, 0]))))


def record(outputs, T_base_lidar: np.ndarray, config: LidarOdometryConfig | None = None) -> Drive:
    drive = Drive(odometry=LidarOdometry(config, T_base_lidar))
    previous = None
    for out in outputs:
        drive.outputs.append((out.stamp, out.messages))
        drive.truth[out.stamp] = planar(out.truth_robot.pose)
        if previous is not None:
            drive.distance += math.hypot(out.truth_robot.pose.x - previous.x, out.truth_robot.pose.y - previous.y)
        drive.distance_after[out.stamp] = drive.distance
        previous = out.truth_robot.pose
        started = time.perf_counter()
        inc = drive.odometry.register(out.stamp, out.messages["lidar"].points)
        drive.register_s.append(time.perf_counter() - started)
        if inc is not None:
            drive.increments.append(inc)
    return drive


@pytest.fixture(scope="module")
def campus_world(tmp_path_factory):
    path = campus_module.campus_file.__wrapped__(tmp_path_factory.mktemp("campus"))
    return load_world(path, seed=0, synthetic_density=2.0, origin=(CAMPUS.lat0, CAMPUS.lon0))


@pytest.fixture(scope="module")
def campus_drive(campus_world) -> Drive:
    # a light crowd: a pedestrian walks through the robot at t = 13 s (blinds the LiDAR)
    crowd = CrowdConfig(pedestrians=4, vehicles=0, quasi_static=2)
    sim = Simulation(campus_world, SimulationConfig(crowd=crowd), seed=1, start=start_state(CAMPUS_ROUTE))
    drive = record(follow(sim, CAMPUS_ROUTE, max_steps=CAMPUS_STEPS), sim.config.lidar.T_base_lidar)
    drive.frame = campus_world.frame
    return drive


# ---------------------------------------------------------------------- increments vs truth

def test_increments_follow_the_truth_on_the_campus(campus_drive):
    d = campus_drive
    counts = d.odometry.counts
    errors = np.array([increment_error(inc, d.truth) for inc in d.increments])
    warm = errors[10:]  # after the first anchor's warm-up
    drift, yaw_drift = d.final_error()
    ms = 1e3 * np.asarray(d.register_s[1:])
    print(f"\ncampus: {d.distance:.1f} m, drift {drift:.3f} m ({100 * drift / d.distance:.2f} %), "
          f"yaw {math.degrees(yaw_drift):.2f} deg; per-scan error std x {1e3 * warm[:, 0].std():.1f} "
          f"y {1e3 * warm[:, 1].std():.1f} mm yaw {1e3 * warm[:, 2].std():.2f} mrad; "
          f"register {np.median(ms):.1f} ms median, {np.percentile(ms, 95):.1f} ms p95; {counts}")
    assert d.distance > 30.0
    assert len(d.increments) >= CAMPUS_STEPS - 10, counts
    # measured: 0.59 % and -0.17° over 35 m; per-scan std 13 / 10 mm and 0.3 mrad
    assert drift < 0.02 * d.distance, f"drift {drift:.3f} m over {d.distance:.1f} m"
    assert abs(yaw_drift) < math.radians(1.0), f"yaw drift {math.degrees(yaw_drift):.2f} deg"
    assert np.percentile(np.hypot(warm[:, 0], warm[:, 1]), 95) < 0.04
    assert np.max(np.abs(errors[:, 2])) < 0.01
    # a pedestrian walks through the robot at 13 s (with this seed: 4 spoilt scans): each one
    # caught, and kiss-icp rebuilt from the good scans, so nothing had to anchor again
    failed = counts["failed_fit"] + counts["failed_jump"] + counts["failed_icp"]
    assert counts["reseeded"] == failed and counts["anchored"] == 1, counts


def test_increments_chain_and_pose_accumulates(campus_drive):
    incs = campus_drive.increments
    assert all(b.stamp_from == a.stamp for a, b in zip(incs, incs[1:], strict=False))
    assert all(inc.cov.shape == (3, 3) and np.allclose(inc.cov, inc.cov.T) for inc in incs)
    assert all(np.all(np.linalg.eigvalsh(inc.cov) > 0) for inc in incs)
    pose = np.eye(3)
    for inc in incs:
        pose = pose @ se2(inc.dx, inc.dy, inc.dyaw)
    P = campus_drive.odometry.pose  # 4x4: the same chain in 3D (tiny tilts: centimetres apart)
    assert P[:2, 3] == pytest.approx(pose[:2, 2], abs=0.05)
    assert math.atan2(P[1, 0], P[0, 0]) == pytest.approx(math.atan2(pose[1, 0], pose[0, 0]), abs=2e-3)


def test_covariance_is_honest_on_the_campus(campus_drive):
    d = campus_drive
    nees = np.array([e @ np.linalg.solve(inc.cov, e) for inc in d.increments[10:]
                     for e in [increment_error(inc, d.truth)]])
    # 3 dof: mean 3 if exact; conservative is fine, overconfident is not (EKF gate: 21.1)
    assert np.mean(nees) < 3.0, np.mean(nees)
    assert np.mean(nees > 21.1) < 0.01


def test_an_offset_and_turned_lidar_gives_base_increments(campus_world):
    # 0.4 m ahead of the base, 1 m up, facing left: a wrong lever arm would show in the turn
    T = transform(x=0.4, y=0.1, z=1.0, yaw=math.pi / 2)
    config = SimulationConfig(lidar=LidarConfig(T_base_lidar=T), crowd=CrowdConfig(pedestrians=0, vehicles=0, quasi_static=0))
    route = [(30.0, -20.0), (40.0, -20.0), (40.0, -10.0)]
    sim = Simulation(campus_world, config, seed=2, start=start_state(route))
    drive = record(follow(sim, route, max_steps=120), T)
    errors = np.array([increment_error(inc, drive.truth) for inc in drive.increments])
    turning = [i for i, inc in enumerate(drive.increments) if abs(inc.dyaw) > 0.03]
    assert len(drive.increments) >= 110 and len(turning) >= 10
    # measured: bias 0.6 / 0.2 mm (1.5 / 0.7 mm in the turn), per-scan noise 31 mm p95. Leaving
    # out the lever arm biases the turn's dy by 22 mm; leaving out the mount's yaw, by 100+ mm.
    assert np.all(np.abs(errors[10:, :2].mean(axis=0)) < 0.005), errors[10:, :2].mean(axis=0)
    assert np.all(np.abs(errors[turning, :2].mean(axis=0)) < 0.008), errors[turning, :2].mean(axis=0)
    assert np.percentile(np.hypot(errors[10:, 0], errors[10:, 1]), 95) < 0.05


# ---------------------------------------------------------------------- fused into the EKF

def run_ekf(drive: Drive, lidar: bool) -> tuple[EgoEstimator, list[float]]:
    ego = EgoEstimator(drive.frame)
    by_stamp = {inc.stamp: inc for inc in drive.increments}
    errors = []
    for stamp, messages in drive.outputs:
        ego.update_imu(messages["imu"])
        ego.update_odometry(messages["wheel_odometry"])
        if "gnss" in messages and stamp <= GNSS_UNTIL:
            ego.update_gnss(messages["gnss"])
        inc = by_stamp.get(stamp)
        if lidar and inc is not None and ego.initialised:
            ego.update_relative_pose(inc.stamp, inc.dx, inc.dy, inc.dyaw, inc.cov, stamp_from=inc.stamp_from)
        if ego.initialised and stamp > GNSS_UNTIL:
            p, true = ego.state_message(stamp).pose, drive.truth[stamp]
            errors.append(math.hypot(p.x - true[0, 2], p.y - true[1, 2]))
    return ego, errors


def outage_distance(drive: Drive) -> float:
    return drive.distance - max(d for t, d in drive.distance_after.items() if t <= GNSS_UNTIL)


def test_lidar_odometry_keeps_the_ekf_closer_without_gnss(campus_drive):
    plain, plain_err = run_ekf(campus_drive, lidar=False)
    fused, fused_err = run_ekf(campus_drive, lidar=True)
    outage = outage_distance(campus_drive)
    print(f"\nEKF without GNSS over {outage:.1f} m: odometry + IMU {plain_err[-1]:.3f} m "
          f"({100 * plain_err[-1] / outage:.2f} %), + LiDAR {fused_err[-1]:.3f} m "
          f"({100 * fused_err[-1] / outage:.2f} %); counts {fused.counts}")
    # measured: 1.86 % (this robot's wheels read 2.2 % short) against 0.74 %
    assert fused.counts["lidar_used"] > 0.9 * len(campus_drive.increments)
    assert fused.counts["lidar_rejected"] <= 5
    assert fused_err[-1] < 0.5 * plain_err[-1]
    assert max(fused_err) < 0.01 * outage + 0.1
    assert "lidar_odometry" in fused.sources()


# ---------------------------------------------------------------------- failures

@pytest.fixture(scope="module")
def clouds(campus_drive) -> list[tuple[float, np.ndarray]]:
    return [(stamp, m["lidar"].points) for stamp, m in campus_drive.outputs[:60]]


def fresh(**config) -> LidarOdometry:
    return LidarOdometry(LidarOdometryConfig(**config), SimulationConfig().lidar.T_base_lidar)


def check(inc: OdometryIncrement | None, truth: dict[float, np.ndarray], tolerance: float = 0.05) -> None:
    assert inc is not None
    e = increment_error(inc, truth)
    assert math.hypot(e[0], e[1]) < tolerance and abs(e[2]) < 0.01, e


def test_bad_scans_are_refused_counted_and_recovered_from(campus_drive, clouds):
    truth = campus_drive.truth
    lo = fresh()
    assert lo.register(*clouds[0]) is None and lo.counts["anchored"] == 1
    for stamp, points in clouds[1:30]:
        assert lo.register(stamp, points) is not None
    last = clouds[29][0]
    (s30, p30), (s31, p31), (s32, p32), (s33, p33) = clouds[30:34]
    # an empty cloud and an all-NaN one never reach kiss-icp: nothing is reset
    assert lo.register(s30, np.zeros((0, 3), np.float32)) is None
    assert lo.register(s30 + 0.01, np.full((500, 3), np.nan, np.float32)) is None
    assert lo.counts["failed_points"] == 2 and lo.counts["nonfinite_points"] == 500
    # a repeated stamp, a backwards one, a NaN one: dropped
    assert lo.register(s30, p30) is None and lo.register(last - 1.0, p30) is None
    assert lo.register(math.nan, p30) is None
    assert lo.counts["bad_stamp"] == 3
    inc = lo.register(s31, p31)  # spans the dropped scans: from the last good one
    assert inc.stamp_from == last
    check(inc, truth)
    # a cloud 20 m off: ICP converges to something small, the overlap check catches it
    assert lo.register(s32, p32 + np.float32([20.0, 0.0, 0.0])) is None
    assert lo.counts["failed_fit"] + lo.counts["failed_jump"] == 1 and lo.counts["reseeded"] == 1
    inc = lo.register(s33, p33)  # kiss-icp rebuilt from the recent good scans: no anchoring
    assert inc.stamp_from == s31 and lo.counts["anchored"] == 1
    check(inc, truth)
    for stamp, points in clouds[34:45]:
        check(lo.register(stamp, points), truth)
    assert lo.counts["failed_icp"] == 0


def test_without_reseeding_a_failure_anchors_afresh(campus_drive, clouds):
    lo = fresh(reseed_scans=0)
    for stamp, points in clouds[:20]:
        lo.register(stamp, points)
    (s20, p20), (s21, p21), (s22, p22) = clouds[20:23]
    assert lo.register(s20, p20 + np.float32([20.0, 0.0, 0.0])) is None
    assert lo.counts["failed_fit"] + lo.counts["failed_jump"] == 1
    assert lo.register(s21, p21) is None and lo.counts["anchored"] == 2  # anchors
    inc = lo.register(s22, p22)
    assert inc is not None and inc.stamp_from == s21
    check(inc, campus_drive.truth, tolerance=0.08)  # a fresh map: a little short at first
    assert inc.cov[0, 0] > 10 * fresh().covariance(np.eye(4))[0][0, 0]  # warm-up


def test_a_gap_anchors_afresh_and_a_huge_jump_is_refused(campus_drive, clouds):
    lo = fresh(max_gap_s=0.5)
    for stamp, points in clouds[:10]:
        lo.register(stamp, points)
    assert lo.register(clouds[10][0] + 5.0, clouds[10][1]) is None  # 5 s of silence
    assert lo.counts["gap"] == 1 and lo.counts["anchored"] == 2
    assert lo.register(clouds[11][0] + 5.0, clouds[11][1]) is not None
    # a bound on the motion per scan: at full speed (0.12 m per scan) every scan is over it
    lo = fresh(max_translation_m=0.05)
    for stamp, points in clouds[20:30]:
        lo.register(stamp, points)
    assert lo.counts["failed_jump"] == 9 and lo.counts["used"] == 0, lo.counts


def test_partly_nan_clouds_and_bad_shapes(campus_drive, clouds):
    lo = fresh()
    for stamp, points in clouds[:10]:
        lo.register(stamp, points)
    stamp, points = clouds[10]
    holed = points.copy()
    holed[::7] = np.nan  # an organised cloud marks no-returns with NaN
    check(lo.register(stamp, holed), campus_drive.truth)
    assert lo.counts["nonfinite_points"] == len(points[::7])
    assert lo.register(clouds[11][0], points[:, :2]) is None  # not (N, 3)
    assert lo.counts["failed_points"] == 1


def test_deskew_with_equal_or_spread_timestamps_does_not_abort(campus_drive, clouds):
    # kiss-icp divides per-point times by (max - min): equal times would abort the process
    lo = fresh(deskew=True)
    for stamp, points in clouds[:12]:
        n = len(points)
        times = np.full(n, stamp) if stamp < clouds[6][0] else np.linspace(stamp - 0.1, stamp, n)
        lo.register(stamp, points, times)
    assert lo.counts["used"] == 11 and lo.counts["failed_icp"] == 0


# ---------------------------------------------------------------------- geometry and the covariance

def wall_points(y: float, x0: float, x1: float, rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    return np.column_stack([rng.uniform(x0, x1, n), np.full(n, y), rng.uniform(-0.5, 3.0, n)])


def test_a_corridor_inflates_the_covariance_along_it():
    rng = np.random.default_rng(0)
    lo = LidarOdometry(LidarOdometryConfig(), transform(z=1.0))
    corridor = np.vstack([wall_points(-4.0, -40, 40, rng), wall_points(5.0, -40, 40, rng)])
    room = np.vstack([corridor, wall_points(0.0, -4, 5, rng)[:, [1, 0, 2]] + [12.0, 0.0, 0.0],
                      wall_points(0.0, -4, 5, rng)[:, [1, 0, 2]] - [15.0, 0.0, 0.0]])
    step = np.eye(4)
    step[0, 3] = 0.12
    sigmas = {}
    for name, cloud in (("corridor", corridor), ("room", room)):
        source = cloud[rng.choice(len(cloud), 800, replace=False)]
        info = lo.planar_information(source, cloud, cKDTree(cloud))
        cov, constraint = lo.covariance(step, info)
        sigmas[name] = (math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1]), constraint)
    along, across, weakest = sigmas["corridor"]
    assert weakest < 0.01 and along > 0.3 and across < 0.02, sigmas
    assert sigmas["room"][0] < 0.05 and sigmas["room"][2] > 0.05, sigmas
    nominal, _ = lo.covariance(step)
    assert math.sqrt(nominal[0, 0]) == pytest.approx(0.006 + 0.03 * 0.12)


def test_rejects_a_bad_mount():
    with pytest.raises(ValueError):
        LidarOdometry(T_base_lidar=np.eye(3))
    with pytest.raises(ValueError):
        LidarOdometry(T_base_lidar=np.full((4, 4), np.nan))


# ---------------------------------------------------------------------- slow: 500 m of Helsinki

@pytest.mark.slow
def test_a_500_m_walk_through_helsinki():
    world = load_world(None, seed=0)
    sim = Simulation(world, SimulationConfig(), seed=1)  # the default crowd: 40 people, 8 cars
    drive = record(drive_route(sim, 500.0), sim.config.lidar.T_base_lidar)
    drive.frame = world.frame
    drift, yaw_drift = drive.final_error()
    plain, plain_err = run_ekf(drive, lidar=False)
    fused, fused_err = run_ekf(drive, lidar=True)
    errors = np.array([increment_error(inc, drive.truth) for inc in drive.increments])
    nees = np.array([e @ np.linalg.solve(inc.cov, e) for inc, e in zip(drive.increments, errors, strict=True)])
    ms = 1e3 * np.asarray(drive.register_s[1:])
    constraint = np.array([inc.constraint for inc in drive.increments])
    print(f"\nHelsinki {drive.distance:.0f} m: kiss-icp alone drift {drift:.2f} m "
          f"({100 * drift / drive.distance:.2f} %), yaw {math.degrees(yaw_drift):.2f} deg; "
          f"EKF without GNSS: odometry + IMU {plain_err[-1]:.2f} m ({100 * plain_err[-1] / drive.distance:.2f} %), "
          f"+ LiDAR {fused_err[-1]:.2f} m ({100 * fused_err[-1] / drive.distance:.2f} %), worst {max(fused_err):.2f} m; "
          f"degenerate scans (constraint < 0.1) {100 * np.mean(constraint < 0.1):.0f} %; "
          f"NEES mean {nees.mean():.2f}, > 21.1: {100 * np.mean(nees > 21.1):.1f} %; "
          f"register {np.median(ms):.1f} ms median, {np.percentile(ms, 95):.1f} ms p95, {ms.max():.0f} ms max; "
          f"{drive.odometry.counts}; EKF {fused.counts}")
    # measured (seed 1, 499 m): kiss-icp alone 20 % (it reports standing still in the facade
    # canyons: 27 % of the scans constrain the motion along the street < 0.1 of the reference),
    # EKF odometry + IMU 1.95 %, + LiDAR 1.69 %; NEES 0.76, 0.1 % beyond the gate
    assert drive.distance > 450.0
    assert len(drive.increments) > 0.95 * len(drive.outputs)
    assert nees.mean() < 3.0 and np.mean(nees > 21.1) < 0.01
    assert fused.counts["lidar_rejected"] < 0.01 * fused.counts["lidar_used"]
    assert fused_err[-1] < plain_err[-1]
    assert fused_err[-1] < 0.025 * drive.distance
