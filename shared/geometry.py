"""Small geometry shared by perception's cores: rigid transforms and the oriented box of a point set.

`fit_box` is the minimum-area rectangle of the points' footprint (rotating calipers, shapely's
`oriented_envelope`) extruded over their height: the minimum-volume box among those standing
upright, which is what a ground robot wants for things on the ground. A footprint with no
area (a LiDAR that sees one flat face of an object from square on) gives a box of zero width
along the face's normal; `min_extent_m` pads every side so the box still has a size.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import shapely

from shared.messages import Box3D, Pose, Vec3


class FittedBox(NamedTuple):
    center: tuple[float, float, float]
    size: tuple[float, float, float]  # length (along yaw), width, height
    yaw: float

    def message(self) -> Box3D:
        return Box3D(
            center=Vec3(x=self.center[0], y=self.center[1], z=self.center[2]),
            size=Vec3(x=self.size[0], y=self.size[1], z=self.size[2]),
            yaw=self.yaw,
        )


def transform_points(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(N, 3) points through the 4x4 rigid transform T."""
    return points @ T[:3, :3].T + T[:3, 3]


def planar_transform(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """4x4 of a pose on the ground plane (yaw about z)."""
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = (x, y, z)
    return T


def pose_matrix(pose: Pose) -> np.ndarray:
    return planar_transform(pose.x, pose.y, pose.yaw, pose.z)


def fit_box(points: np.ndarray, min_extent_m: float = 0.05) -> FittedBox:
    """The upright minimum-area box of (N >= 1, 3) points. Yaw is that of the box's long side,
    in (-pi/2, pi/2]."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"fit_box takes (N >= 1, 3) points, got shape {points.shape}")
    z0, z1 = float(points[:, 2].min()), float(points[:, 2].max())
    envelope = shapely.oriented_envelope(shapely.MultiPoint(points[:, :2]))
    corners = np.asarray(envelope.exterior.coords)[:4] if envelope.geom_type == "Polygon" else None
    if corners is None:  # all points on a line (or one point): the line is the box
        xy = points[:, :2]
        centre = xy.mean(axis=0)
        spread = xy - centre
        if len(xy) > 1 and np.abs(spread).max() > 0:
            axis = np.linalg.svd(spread, full_matrices=False)[2][0]
        else:
            axis = np.array([1.0, 0.0])
        along = spread @ axis
        length, width = float(along.max() - along.min()), 0.0
        centre = centre + axis * (along.max() + along.min()) / 2
        yaw = math.atan2(axis[1], axis[0])
    else:
        edge_a, edge_b = corners[1] - corners[0], corners[2] - corners[1]
        la, lb = float(np.hypot(*edge_a)), float(np.hypot(*edge_b))
        long_edge = edge_a if la >= lb else edge_b
        length, width = max(la, lb), min(la, lb)
        centre = corners.mean(axis=0)
        yaw = math.atan2(long_edge[1], long_edge[0])
    if yaw > math.pi / 2:
        yaw -= math.pi
    elif yaw <= -math.pi / 2:
        yaw += math.pi
    size = (max(length, min_extent_m), max(width, min_extent_m), max(z1 - z0, min_extent_m))
    return FittedBox((float(centre[0]), float(centre[1]), (z0 + z1) / 2), size, yaw)


def in_boxes(points: np.ndarray, boxes: list[Box3D], margin_m: float = 0.0) -> np.ndarray:
    """(N,) bool: which of the (N, 3) points lie in any of the boxes grown by `margin_m`
    (the footprint, rotated by the box's yaw, and its height)."""
    mask = np.zeros(len(points), dtype=bool)
    for box in boxes:
        c, s = math.cos(box.yaw), math.sin(box.yaw)
        dx = points[:, 0] - box.center.x
        dy = points[:, 1] - box.center.y
        along, across = c * dx + s * dy, -s * dx + c * dy
        mask |= ((np.abs(along) <= box.size.x / 2 + margin_m)
                 & (np.abs(across) <= box.size.y / 2 + margin_m)
                 & (np.abs(points[:, 2] - box.center.z) <= box.size.z / 2 + margin_m))
    return mask
