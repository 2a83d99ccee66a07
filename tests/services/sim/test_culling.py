"""The sensors cast the movers' scene only for rays that can reach a mover: the result must be
exactly what casting every ray gives."""

from __future__ import annotations

import numpy as np
import pytest

from services.sim.scene import Scene
from services.sim.sensors.camera import Camera
from services.sim.sensors.lidar import Lidar


@pytest.fixture
def scene() -> Scene:
    s = Scene((-60, -60, 60, 60))
    s.add_box((8.0, 0.0), (2.0, 2.0, 3.0), 0.0, "box")
    s.add_extruded_polygon(np.array([[-20, -20], [-10, -20], [-10, -10], [-20, -10]]), 8.0, "house")
    rng = np.random.default_rng(0)
    for k in range(25):  # people and carts all around, some behind, some far
        iid = s.add_mover_cylinder(0.3, 1.75, ("p", k)) if k % 3 else s.add_mover_box((0.9, 0.6, 1.0), ("c", k))
        x, y = rng.uniform(-40, 40, 2)
        s.set_mover_pose(iid, x, y, rng.uniform(-np.pi, np.pi))
    s.set_mover_pose(s.ids_for_key(("p", 1))[0], 3.0, 0.5)  # close, in front
    s.set_mover_pose(s.ids_for_key(("c", 0))[0], -4.0, 0.0, 0.7)  # close, behind
    return s


@pytest.mark.parametrize("yaw", [0.0, 1.0, np.pi, -2.5])
def test_lidar_with_culling_sees_exactly_what_a_full_cast_sees(scene, yaw):
    lidar = Lidar()
    culled = lidar.scan(scene, (0.0, 0.0, yaw), np.random.default_rng(1))
    lidar._mover_rays = lambda scene, T: None  # cast every ray at the movers
    full = lidar.scan(scene, (0.0, 0.0, yaw), np.random.default_rng(1))
    assert np.array_equal(culled.instance_ids, full.instance_ids)
    assert np.array_equal(culled.points, full.points)
    movers = {i for i in full.instance_ids if scene.instance(int(i)).dynamic}
    assert len(movers) >= 2  # the test does exercise movers


@pytest.mark.parametrize("yaw", [0.0, 1.0, np.pi])
def test_camera_with_culling_sees_exactly_what_a_full_cast_sees(scene, yaw):
    camera = Camera()
    culled = camera.render(scene, (0.0, 0.0, yaw))
    camera._mover_pixels = lambda scene, T: None
    full = camera.render(scene, (0.0, 0.0, yaw))
    assert np.array_equal(culled.ids, full.ids)
    assert np.array_equal(culled.depth, full.depth)
