"""The simulated robot body: a unicycle with velocity and acceleration limits.

Pure core: no clock, no I/O. Frame: the local ENU map frame (metres, x east, y north), yaw
counter-clockwise from east in radians, wrapped to (-pi, pi].

One step of `Unicycle.step`:

1. the commanded (v, omega) are clamped to [v_min, v_max] and [-omega_max, omega_max]
   (a non-finite command is treated as 0: the robot brakes rather than integrating NaN);
2. the actual (v, omega) move towards them by at most a_max * dt and alpha_max * dt;
3. the pose is integrated exactly for that constant (v, omega) over dt: an arc of curvature
   omega / v, a straight line when omega is ~0 (one formula for both, see `_advance`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared.angles import wrap_angle


class UnicycleLimits(BaseModel):
    """What the base can do. Speeds in m/s and rad/s, accelerations in m/s^2 and rad/s^2."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    v_max: float = Field(1.5, gt=0, description="top forward speed, m/s")
    v_min: float = Field(-0.5, le=0, description="top reverse speed (negative or 0), m/s")
    omega_max: float = Field(1.5, gt=0, description="top yaw rate, rad/s")
    a_max: float = Field(1.0, gt=0, description="linear acceleration limit, m/s^2")
    alpha_max: float = Field(3.0, gt=0, description="angular acceleration limit, rad/s^2")
    radius_m: float = Field(0.35, gt=0, description="footprint radius, m")

    @model_validator(mode="after")
    def _finite(self) -> UnicycleLimits:
        for name in type(self).model_fields:
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        return self


@dataclass(frozen=True, slots=True)
class RobotState:
    """Pose (x, y, yaw) in the map frame and body velocities (v forward, omega yaw rate)."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    v: float = 0.0
    omega: float = 0.0

    @property
    def xy(self) -> tuple[float, float]:
        return (self.x, self.y)


def _clamp(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


def _advance(
    x: float, y: float, yaw: float, v: float, omega: float, dt: float
) -> tuple[float, float, float]:
    """Exact pose after moving at constant (v, omega) for dt.

    The displacement is the chord of the arc: length v*dt*sinc(h), direction yaw + h, with
    h = omega*dt/2. That is the closed form of the arc for any omega and tends smoothly to
    the straight line as omega -> 0 (no division by a tiny omega).
    """
    half = 0.5 * omega * dt
    if abs(half) < 1e-6:
        sinc = 1.0 - half * half / 6.0
    else:
        sinc = math.sin(half) / half
    chord = v * dt * sinc
    heading = yaw + half
    return (
        x + chord * math.cos(heading),
        y + chord * math.sin(heading),
        wrap_angle(yaw + omega * dt),
    )


class Unicycle:
    """Steps a `RobotState` under velocity commands, honouring `UnicycleLimits`."""

    def __init__(self, limits: UnicycleLimits | None = None) -> None:
        self.limits = limits if limits is not None else UnicycleLimits()

    def clamp_command(self, cmd_v: float, cmd_omega: float) -> tuple[float, float]:
        """The command the base will try to reach: within the speed limits, 0 if not finite."""
        lim = self.limits
        v = _clamp(float(cmd_v), lim.v_min, lim.v_max) if math.isfinite(cmd_v) else 0.0
        w = (
            _clamp(float(cmd_omega), -lim.omega_max, lim.omega_max)
            if math.isfinite(cmd_omega)
            else 0.0
        )
        return v, w

    def step(self, state: RobotState, cmd_v: float, cmd_omega: float, dt: float) -> RobotState:
        """The state after dt seconds under the command (cmd_v m/s, cmd_omega rad/s)."""
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be positive and finite, not {dt}")
        lim = self.limits
        target_v, target_w = self.clamp_command(cmd_v, cmd_omega)
        dv = lim.a_max * dt
        dw = lim.alpha_max * dt
        v = _clamp(target_v, state.v - dv, state.v + dv)
        w = _clamp(target_w, state.omega - dw, state.omega + dw)
        # a state already outside the speed limits (set by hand) is brought inside at once
        v = _clamp(v, lim.v_min, lim.v_max)
        w = _clamp(w, -lim.omega_max, lim.omega_max)
        x, y, yaw = _advance(state.x, state.y, state.yaw, v, w, dt)
        return RobotState(x=x, y=y, yaw=yaw, v=v, omega=w)
