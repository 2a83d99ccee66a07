"""Clusters from a simulated scan: people and a car found where they stand, walls ignored."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.perception.clustering import (
    ClusteringConfig,
    cluster,
    fit_ground_plane,
    remove_ground,
    to_map,
)
from services.sim.scene import Scene
from services.sim.sensors.lidar import Lidar


@pytest.fixture
def scan():
    scene = Scene((-50, -50, 50, 50))
    scene.add_extruded_polygon(np.array([[-30, 10], [30, 10], [30, 20], [-30, 20]]), 10.0, "wall")
    people = [(6.0, 1.0), (-5.0, -4.0)]
    for k, (x, y) in enumerate(people):
        scene.set_mover_pose(scene.add_mover_cylinder(0.3, 1.75, ("p", k)), x, y)
    scene.set_mover_pose(scene.add_mover_box((4.2, 1.8, 1.5), "car"), 3.0, -8.0, 0.3)
    lidar = Lidar()
    pose = (0.0, 0.0, 0.4)
    out = lidar.scan(scene, pose, np.random.default_rng(0))
    return to_map(out.points, lidar.pose_in_map(pose)), people


def test_ground_is_removed(scan):
    points, _ = scan
    above = remove_ground(points, ClusteringConfig())
    assert len(above) < 0.6 * len(points)
    assert (above[:, 2] > 0.1).all()


def test_people_and_the_car_are_clustered_where_they_are(scan):
    points, people = scan
    detections = cluster(remove_ground(points, ClusteringConfig()), (0.0, 0.0))
    for x, y in people:
        nearest = min(detections, key=lambda d: math.hypot(d.x - x, d.y - y))
        assert math.hypot(nearest.x - x, nearest.y - y) < 0.4
        assert 1.2 < nearest.size[2] < 2.0
    car = min(detections, key=lambda d: math.hypot(d.x - 3.0, d.y + 8.0))
    assert math.hypot(car.x - 3.0, car.y + 8.0) < 1.0
    assert 1.5 < max(car.size[:2]) < 4.8  # only the side facing the sensor is seen
    assert all(d.y < 9.0 for d in detections)  # the 60 m wall is structure, not an object


def test_the_ground_fitted_on_a_sample_splits_the_scan_as_a_fit_on_every_point_does(scan):
    points, _ = scan
    config = ClusteringConfig()
    assert len(points) > 3 * config.ground_sample_points  # the sampled path
    low = points[points[:, 2] < np.percentile(points[:, 2], 40) + 0.5]
    n, d, _ = fit_ground_plane(low, config)
    on_every_point = np.abs(points @ n + d) > config.ground_tolerance_m
    above = remove_ground(points, config)
    assert abs(len(above) - on_every_point.sum()) <= 0.005 * len(points)
    assert np.array_equal(above, remove_ground(points, config))  # seeded: the same split every time
