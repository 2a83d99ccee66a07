"""Shared geometry: which points lie in which boxes."""

from __future__ import annotations

import math

import numpy as np

from shared.geometry import in_boxes
from shared.messages import Box3D, Vec3


def test_in_boxes_matches_a_rotated_footprint() -> None:
    box = Box3D(center=Vec3(x=1.0, y=2.0, z=1.0), size=Vec3(x=4.0, y=1.0, z=2.0), yaw=math.pi / 2)
    pts = np.array([[1.0, 3.9, 1.0], [2.0, 2.0, 1.0], [1.0, 2.0, 2.5], [1.6, 2.0, 0.5]])
    assert in_boxes(pts, [box]).tolist() == [True, False, False, False]
    assert in_boxes(pts, [box], margin_m=0.2).tolist() == [True, False, False, True]


