"""From a LiDAR scan to object-sized clusters: the tracker's detections.

Steps: take the points into the map frame (the ego pose), drop the ground (a RANSAC plane
fit; points within `ground_tolerance_m` of it), thin the rest on a voxel grid, cluster
by density (DBSCAN, open3d), and keep clusters the size of a person, a bike or a car; walls
and buildings are far larger and are left to the map. Each cluster becomes a `Detection3D`
with its centroid and a minimum-area oriented box (`geometry.fit_box`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from services.perception.tracking import Detection3D
from shared.geometry import fit_box, transform_points


@dataclass
class ClusteringConfig:
    ground_tolerance_m: float = 0.15
    ground_ransac_iterations: int = 60
    ground_sample_points: int = 3000  # the ground plane is fitted on at most this many of a sweep's points
    voxel_m: float = 0.15
    eps_m: float = 0.5  # DBSCAN neighbourhood
    min_points: int = 5
    max_footprint_m: float = 6.0  # longer than a car: structure, not an object
    min_height_m: float = 0.3
    max_height_m: float = 3.0
    max_range_m: float = 35.0


def to_map(points_sensor: np.ndarray, T_map_sensor: np.ndarray) -> np.ndarray:
    return transform_points(points_sensor, T_map_sensor)


def fit_ground_plane(points: np.ndarray, config: ClusteringConfig, seed: int = 0) -> tuple[np.ndarray, float, int] | None:
    """RANSAC: the plane (unit normal n, offset d with n·p + d = 0) with the most points within
    `ground_tolerance_m`, refined by least squares on them; with its inlier count. None below
    three points. Our own (numpy, seeded) rather than open3d's, whose samples are drawn on
    several threads and so differ from run to run on the same scan."""
    if len(points) < 3:
        return None
    rng = np.random.default_rng(seed)
    triples = points[rng.integers(0, len(points), size=(config.ground_ransac_iterations, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-9
    if not ok.any():
        return None
    normals = normals[ok] / norms[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, triples[ok, 0])
    inliers = np.count_nonzero(np.abs(points @ normals.T + offsets) <= config.ground_tolerance_m, axis=0)
    best = int(np.argmax(inliers))
    n, d = normals[best], offsets[best]
    members = points[np.abs(points @ n + d) <= config.ground_tolerance_m]
    if len(members) >= 3:  # least-squares refinement: the normal is the smallest principal axis
        centre = members.mean(axis=0)
        spread = members - centre
        # of the 3x3 scatter matrix (eigh, ascending): the same axis as an SVD of the members
        n = np.linalg.eigh(spread.T @ spread)[1][:, 0]
        d = -float(n @ centre)
    if n[2] < 0:
        n, d = -n, -d
    return n, float(d), len(members)


def remove_ground(points: np.ndarray, config: ClusteringConfig, seed: int = 0) -> np.ndarray:
    """Points off the dominant near-horizontal plane (map frame, z up). The plane is found and
    refined on a random sample of `ground_sample_points` (a plane's three numbers do not need a
    sweep's tens of thousands of points, and the fit on all of them was most of the clustering
    stage's time); only the final split looks at every point."""
    if len(points) < 10:
        return points
    rng = np.random.default_rng(seed)
    # drawn with replacement: a repeated point weighs a plane no differently, and it is an
    # order of magnitude cheaper than a draw without (a strided slice would follow the scan's
    # ring order and could miss the ground rings altogether)
    sample = points if len(points) <= config.ground_sample_points else points[rng.integers(0, len(points), config.ground_sample_points)]
    low = sample[sample[:, 2] < np.percentile(sample[:, 2], 40) + 0.5]
    plane = fit_ground_plane(low.astype(np.float64), config, seed)
    if plane is None or abs(plane[0][2]) < 0.9 or plane[2] < 0.2 * len(low):  # not a ground plane: fall back to height
        ground_z = float(np.percentile(sample[:, 2], 5))
        return points[points[:, 2] > ground_z + config.ground_tolerance_m]
    n, d, _ = plane
    return points[np.abs(points @ n + d) > config.ground_tolerance_m]


def cluster(points_map: np.ndarray, sensor_xy: tuple[float, float], config: ClusteringConfig | None = None,
            ground_z: float | None = None) -> list[Detection3D]:
    """Object-sized clusters of an above-ground point set (map frame). With `ground_z`, points
    higher than `max_height_m` above it are left out first: facades are most of a street's
    returns and most of DBSCAN's work, and nothing that moves is taller."""
    config = config or ClusteringConfig()
    near = np.hypot(points_map[:, 0] - sensor_xy[0], points_map[:, 1] - sensor_xy[1]) <= config.max_range_m
    if ground_z is not None:
        near &= points_map[:, 2] <= ground_z + config.max_height_m
    pts = points_map[near]
    if len(pts) < config.min_points:
        return []
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    cloud = cloud.voxel_down_sample(config.voxel_m)
    pts = np.asarray(cloud.points)
    labels = np.asarray(cloud.cluster_dbscan(config.eps_m, config.min_points, print_progress=False))
    detections = []
    for k in range(labels.max() + 1 if len(labels) else 0):
        member = pts[labels == k]
        z0, z1 = member[:, 2].min(), member[:, 2].max()
        height = z1 - z0
        if not config.min_height_m <= height <= config.max_height_m:
            continue
        box = fit_box(member)
        length, width = box.size[0] + config.voxel_m, box.size[1] + config.voxel_m  # voxel centres: pad
        if max(length, width) > config.max_footprint_m:
            continue
        (x, y, z), yaw = box.center, box.yaw
        detections.append(Detection3D(x, y, z, (length, width, float(height)), yaw))
    return detections
