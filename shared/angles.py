"""Angles: one convention for the whole system (radians, yaw counter-clockwise from east)."""

from __future__ import annotations

import math


def wrap_angle(angle: float) -> float:
    """`angle` wrapped to (-pi, pi]."""
    wrapped = math.remainder(angle, 2.0 * math.pi)  # in [-pi, pi]
    return math.pi if wrapped <= -math.pi else wrapped
