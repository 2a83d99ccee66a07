"""Open-vocabulary objects in 3D: 2D detections lifted into the map with the LiDAR.

For one camera frame and the LiDAR sweep nearest to it in time:

1. **Project** every LiDAR point into the image, p = K·H·P (H = `CameraInfo.T_camera_lidar`).
   When the sweep and the image were taken at different times, P is first moved by the ego
   motion between them (both LiDAR poses come from the ego estimate), so a robot turning at
   1 rad/s does not smear its objects sideways.
2. **Select** for each detection the points whose pixel lies inside its mask (its box when the
   detector gave no mask) — eq. 3.
3. **Reject mask bleed.** A mask's edge pixels catch the wall behind an object and the
   person walking in front of it; ground returns at its foot fall inside too. Points less than
   `min_height_m` above the ground are dropped, the rest are split into depth clusters (sorted
   by range from the camera, cut wherever consecutive ranges jump by more than
   `depth_gap_m + depth_gap_ratio · range`), and the cluster with the most points wins (the
   nearer on a tie: what is in front is what the detector saw).
4. **Box and pose.** The winning points go into the map frame, ^wP = ^wT_l · ^lP (eq. 4 applied to
   points: the same as fitting the box in the LiDAR frame and composing the poses), and get
   an upright minimum-area box (`geometry.fit_box`); its centre is the object's position.

A LiDAR sees only the faces of an object turned towards it, so the box of a bench seen from
the front is thin and its centre sits on the front face: within half the object's depth of the
truth, which is why the graph fuses many observations from many viewpoints.

Pure: arrays and messages in, observations out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from shared.geometry import FittedBox, fit_box, transform_points
from shared.messages import CameraInfo, Detection2D


@dataclass
class LocalizerConfig:
    near_m: float = 0.3  # points nearer to the camera than this are not projected
    max_range_m: float = 60.0
    min_height_m: float = 0.08  # above the ground plane under the robot: ground returns are not the object
    depth_gap_m: float = 0.6
    depth_gap_ratio: float = 0.04
    min_points: int = 3
    max_size_m: float = 30.0  # a "box" this long is a building facade, not an object


class Projection(NamedTuple):
    """The points of one sweep that land in the image: their indices into the sweep, pixel
    columns and rows (ints), and range from the camera (m)."""

    index: np.ndarray
    u: np.ndarray
    v: np.ndarray
    depth: np.ndarray


class LocatedObject(NamedTuple):
    detection: Detection2D
    box: FittedBox
    points: int  # LiDAR points supporting the box
    rejected: int  # points inside the mask that the bleed rejection dropped


def project(points_lidar: np.ndarray, camera: CameraInfo, config: LocalizerConfig) -> Projection:
    """Pixels of LiDAR points (already in the LiDAR frame at the image's time)."""
    H = np.asarray(camera.T_camera_lidar, np.float64)
    pc = transform_points(np.asarray(points_lidar, np.float64), H)
    z = pc[:, 2]
    ok = (z > config.near_m) & (z < config.max_range_m)
    idx = np.flatnonzero(ok)
    pc = pc[idx]
    K = np.asarray(camera.K, np.float64)
    uvw = pc @ K.T
    u = np.floor(uvw[:, 0] / uvw[:, 2])
    v = np.floor(uvw[:, 1] / uvw[:, 2])
    inside = (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    return Projection(idx[inside], u[inside].astype(np.int64), v[inside].astype(np.int64),
                      np.linalg.norm(pc[inside], axis=1))


def depth_clusters(depth: np.ndarray, config: LocalizerConfig) -> list[np.ndarray]:
    """Index sets of `depth` (1D) split wherever the sorted ranges jump."""
    order = np.argsort(depth, kind="stable")
    d = depth[order]
    gaps = np.diff(d) > config.depth_gap_m + config.depth_gap_ratio * d[:-1]
    return np.split(order, np.flatnonzero(gaps) + 1)


def select(detection: Detection2D, proj: Projection) -> np.ndarray:
    """Positions (into `proj`) of the projected points inside the detection (eq. 3)."""
    if detection.mask is not None:
        return np.flatnonzero(detection.mask[proj.v, proj.u])
    x1, y1, x2, y2 = detection.box
    return np.flatnonzero((proj.u >= np.floor(x1)) & (proj.u < np.ceil(x2)) & (proj.v >= np.floor(y1)) & (proj.v < np.ceil(y2)))


def locate(
    detections: list[Detection2D],
    points_lidar: np.ndarray,
    camera: CameraInfo,
    T_map_lidar: np.ndarray,
    ground_z: float,
    config: LocalizerConfig | None = None,
    T_map_lidar_at_image: np.ndarray | None = None,
) -> list[LocatedObject]:
    """The detections that the sweep supports, with their map-frame boxes.

    `T_map_lidar` is the LiDAR's pose when the sweep was taken; `T_map_lidar_at_image` its pose
    when the image was (default: the same). `ground_z` is the ground's height in the map under
    the robot."""
    config = config or LocalizerConfig()
    if not detections or len(points_lidar) == 0:
        return []
    points = np.asarray(points_lidar, np.float64)
    if T_map_lidar_at_image is not None and not np.allclose(T_map_lidar_at_image, T_map_lidar):
        # the sweep as the LiDAR would have seen it from where it was at the image's time
        points = transform_points(points, np.linalg.inv(T_map_lidar_at_image) @ T_map_lidar)
        T_map_lidar = T_map_lidar_at_image
    proj = project(points, camera, config)
    if len(proj.index) == 0:
        return []
    in_map = transform_points(points[proj.index], T_map_lidar)
    high_enough = in_map[:, 2] > ground_z + config.min_height_m
    located = []
    for det in detections:
        members = select(det, proj)
        total = len(members)
        members = members[high_enough[members]]
        if len(members) < config.min_points:
            continue
        best = max(depth_clusters(proj.depth[members], config), key=lambda c: (len(c), -float(np.min(proj.depth[members][c]))))
        if len(best) < config.min_points:
            continue
        box = fit_box(in_map[members[best]])
        if max(box.size) > config.max_size_m:
            continue
        located.append(LocatedObject(det, box, len(best), total - len(best)))
    return located
