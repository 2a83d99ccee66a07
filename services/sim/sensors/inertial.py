"""GNSS, IMU and wheel odometry models: what a robot's navigation sensors report, with the
errors that make fusion necessary. Pure: truth in, a message out, randomness from the
caller's numpy Generator (so a seed reproduces a run)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from shared.messages import FixQuality, GnssFix, Imu, Vec3, WheelOdometry


@dataclass
class GnssConfig:
    std_m: float = 0.05  # RTK fixed: about 5 cm horizontally
    vertical_std_m: float = 0.10
    # Outages (under trees, beside tall buildings): start with this probability per fix and
    # last a random time; during one the receiver reports NO_FIX and a stale position.
    outage_probability: float = 0.0
    outage_duration_s: tuple[float, float] = (2.0, 8.0)


@dataclass
class GnssModel:
    config: GnssConfig
    to_wgs84: Callable[[float, float, float], tuple[float, float, float]]
    _outage_until: float = -math.inf
    outages: int = 0

    def measure(
        self, stamp: float, x: float, y: float, z: float, rng: np.random.Generator
    ) -> GnssFix:
        c = self.config
        if (
            stamp >= self._outage_until
            and c.outage_probability > 0
            and rng.random() < c.outage_probability
        ):
            self._outage_until = stamp + rng.uniform(*c.outage_duration_s)
            self.outages += 1
        if stamp < self._outage_until:
            lat, lon, alt = self.to_wgs84(x, y, z)
            return GnssFix(
                stamp=stamp,
                lat=lat,
                lon=lon,
                alt=alt,
                quality=FixQuality.NO_FIX,
                std_enu=(1e3, 1e3, 1e3),
            )
        ex, ey = rng.normal(0.0, c.std_m, 2)
        ez = rng.normal(0.0, c.vertical_std_m)
        lat, lon, alt = self.to_wgs84(x + ex, y + ey, z + ez)
        return GnssFix(
            stamp=stamp,
            lat=lat,
            lon=lon,
            alt=alt,
            quality=FixQuality.RTK_FIXED,
            std_enu=(c.std_m, c.std_m, c.vertical_std_m),
        )


@dataclass
class ImuConfig:
    gyro_noise_std: float = 0.005  # rad/s per sample
    gyro_bias_walk_std: float = 0.0005  # rad/s per sqrt(s)
    accel_noise_std: float = 0.05  # m/s² per sample
    orientation_noise_std: float = 0.01  # rad, of the reported yaw


@dataclass
class ImuModel:
    config: ImuConfig = field(default_factory=ImuConfig)
    gyro_bias: float = 0.0

    def measure(
        self,
        stamp: float,
        yaw: float,
        v: float,
        omega: float,
        accel: float,
        dt: float,
        rng: np.random.Generator,
    ) -> Imu:
        """Body-frame readings of a ground robot: yaw rate about z, forward and centripetal
        acceleration plus gravity, and an orientation quaternion from a noisy yaw."""
        c = self.config
        self.gyro_bias += rng.normal(0.0, c.gyro_bias_walk_std * math.sqrt(max(dt, 0.0)))
        wz = omega + self.gyro_bias + rng.normal(0.0, c.gyro_noise_std)
        ax, ay, az = (
            accel + rng.normal(0.0, c.accel_noise_std),
            v * omega + rng.normal(0.0, c.accel_noise_std),
            9.81,
        )
        half = 0.5 * (yaw + rng.normal(0.0, c.orientation_noise_std))
        return Imu(
            stamp=stamp,
            angular_velocity=Vec3(x=0.0, y=0.0, z=wz),
            linear_acceleration=Vec3(x=ax, y=ay, z=az + rng.normal(0.0, c.accel_noise_std)),
            orientation=(0.0, 0.0, math.sin(half), math.cos(half)),
        )


@dataclass
class OdometryConfig:
    # A wheel-radius error makes distance drift proportionally; a track-width error makes
    # heading drift in every turn. Both are fixed per robot (drawn once), noise per reading.
    scale_error_std: float = 0.01
    yaw_rate_scale_error_std: float = 0.02
    linear_noise_std: float = 0.02
    angular_noise_std: float = 0.01


@dataclass
class OdometryModel:
    config: OdometryConfig
    linear_scale: float
    angular_scale: float

    @classmethod
    def for_robot(cls, config: OdometryConfig, rng: np.random.Generator) -> OdometryModel:
        return cls(
            config,
            1.0 + rng.normal(0.0, config.scale_error_std),
            1.0 + rng.normal(0.0, config.yaw_rate_scale_error_std),
        )

    def measure(
        self, stamp: float, v: float, omega: float, rng: np.random.Generator
    ) -> WheelOdometry:
        c = self.config
        return WheelOdometry(
            stamp=stamp,
            linear=v * self.linear_scale + rng.normal(0.0, c.linear_noise_std) * (v != 0.0),
            angular=omega * self.angular_scale
            + rng.normal(0.0, c.angular_noise_std) * (omega != 0.0 or v != 0.0),
        )
