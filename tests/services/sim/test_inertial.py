import math

import numpy as np
import pytest

from services.sim.sensors.inertial import (
    GnssConfig,
    GnssModel,
    ImuConfig,
    ImuModel,
    OdometryConfig,
    OdometryModel,
)
from shared.messages import FixQuality


# a flat-earth stand-in for the map frame: 1e-5 degrees per metre, enough to read errors back
def to_wgs84(x, y, z):
    return 60.0 + y * 1e-5, 25.0 + x * 1e-5, z


def test_gnss_noise_matches_its_configuration():
    rng = np.random.default_rng(1)
    gnss = GnssModel(GnssConfig(std_m=0.05), to_wgs84)
    fixes = [gnss.measure(i * 0.1, 10.0, 20.0, 0.0, rng) for i in range(4000)]
    east = np.array([(f.lon - 25.0) / 1e-5 - 10.0 for f in fixes])
    north = np.array([(f.lat - 60.0) / 1e-5 - 20.0 for f in fixes])
    assert abs(east.mean()) < 0.005 and abs(north.mean()) < 0.005
    assert east.std() == pytest.approx(0.05, rel=0.1) and north.std() == pytest.approx(0.05, rel=0.1)
    assert all(f.quality == FixQuality.RTK_FIXED for f in fixes)


def test_gnss_outages_report_no_fix_for_a_while():
    rng = np.random.default_rng(2)
    gnss = GnssModel(GnssConfig(outage_probability=0.01, outage_duration_s=(2.0, 4.0)), to_wgs84)
    fixes = [gnss.measure(i * 0.1, 0.0, 0.0, 0.0, rng) for i in range(10_000)]
    lost = [f.stamp for f in fixes if f.quality == FixQuality.NO_FIX]
    assert gnss.outages > 5 and lost
    # each outage lasts 2-4 s: 20-40 consecutive fixes at 10 Hz
    runs, run = [], 1
    for a, b in zip(lost, lost[1:], strict=False):
        if b - a < 0.15:
            run += 1
        else:
            runs.append(run)
            run = 1
    runs.append(run)
    assert 15 <= np.median(runs) <= 45


def test_imu_reports_yaw_rate_and_orientation():
    rng = np.random.default_rng(3)
    imu = ImuModel(ImuConfig(gyro_bias_walk_std=0.0))
    readings = [imu.measure(i * 0.01, 1.0, 1.0, 0.5, 0.0, 0.01, rng) for i in range(2000)]
    wz = np.array([r.angular_velocity.z for r in readings])
    assert wz.mean() == pytest.approx(0.5, abs=0.002)
    x, y, z, w = readings[0].orientation
    assert 2 * math.atan2(z, w) == pytest.approx(1.0, abs=0.05)
    assert np.mean([r.linear_acceleration.y for r in readings]) == pytest.approx(0.5, abs=0.01)  # v·ω


def test_wheel_odometry_drifts_by_a_fixed_scale_and_is_silent_when_still():
    rng = np.random.default_rng(4)
    odo = OdometryModel.for_robot(OdometryConfig(scale_error_std=0.02), rng)
    assert odo.linear_scale != 1.0
    distance = sum(odo.measure(i * 0.1, 1.0, 0.0, rng).linear * 0.1 for i in range(1000))
    assert distance == pytest.approx(100.0 * odo.linear_scale, rel=0.01)
    still = odo.measure(0.0, 0.0, 0.0, rng)
    assert still.linear == 0.0 and still.angular == 0.0
