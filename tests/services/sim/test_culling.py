"""The sensors cast the movers' scene only for rays that can reach a mover: the result must be
exactly what casting every ray gives."""

from __future__ import annotations

import numpy as np
import pytest

from services.sim.scene import NO_HIT, Scene
from services.sim.sensors.camera import Camera, Detector, DetectorConfig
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


def _cast_everything(camera: Camera) -> None:
    camera.box_pixels = lambda corners, T: np.ones((camera.config.height, camera.config.width), bool)


@pytest.mark.parametrize("yaw", [0.0, 1.0, np.pi])
def test_camera_with_culling_sees_exactly_what_a_full_cast_sees(scene, yaw):
    camera = Camera()
    culled = camera.render(scene, (0.0, 0.0, yaw))
    _cast_everything(camera)
    full = camera.render(scene, (0.0, 0.0, yaw))
    assert np.array_equal(culled.ids, full.ids)
    assert np.array_equal(culled.depth, full.depth)


@pytest.fixture
def beside() -> tuple[Scene, list[int]]:
    """Boxes all around the camera, two of them reaching behind its plane (the robot passes
    right beside them), a person half behind it, a house in front of a box."""
    s = Scene((-60, -60, 60, 60))
    boxes = [
        s.add_box((0.5, 0.9), (2.0, 0.5, 1.0), 0.0, "beside, left"),
        s.add_box((0.2, -0.8), (1.0, 0.4, 1.5), 0.3, "beside, right"),
        s.add_box((12.0, 3.0), (1.0, 1.0, 1.0), 0.0, "ahead"),
        s.add_box((30.0, -1.0), (0.6, 0.6, 2.0), 0.0, "behind the house"),
        s.add_box((70.0, 0.0), (1.0, 1.0, 1.0), 0.0, "out of range"),
        s.add_box((-5.0, 0.0), (1.0, 1.0, 1.0), 0.0, "behind the camera"),
    ]
    s.add_extruded_polygon(np.array([[20, -5], [25, -5], [25, 5], [20, 5]]), 6.0, "house")
    s.set_mover_pose(s.add_mover_cylinder(0.3, 1.75, "person"), 0.1, 0.6)
    s.set_mover_pose(s.add_mover_box((0.9, 0.6, 1.0), "cart"), 6.0, -1.0, 0.5)
    return s, boxes


@pytest.mark.parametrize("yaw", [0.0, 0.4, -0.6, np.pi / 2])
def test_a_camera_rendering_only_some_instances_sees_them_exactly(beside, yaw):
    """`render(only=...)` casts the pixels that can show those instances or a mover: there it
    matches the full frame, and the rest is left empty."""
    scene, boxes = beside
    camera = Camera()
    culled = camera.render(scene, (0.0, 0.0, yaw), only=boxes)
    full = camera.render(scene, (0.0, 0.0, yaw), only=None)
    movers = [i for i, inst in scene.instances.items() if inst.dynamic]
    shown = np.isin(full.ids, boxes + movers)
    assert shown.any()
    assert np.array_equal(culled.ids[shown], full.ids[shown])
    assert np.array_equal(culled.depth[shown], full.depth[shown])
    cast = culled.ids != NO_HIT  # whatever was cast is what a full frame has there
    assert np.array_equal(culled.ids[cast], full.ids[cast])
    assert np.array_equal(culled.depth[cast], full.depth[cast])
    if yaw == 0.0:  # (at π/2 the box beside the camera fills the frame)
        assert (culled.ids == NO_HIT).mean() > 0.3  # much of the frame is never cast


def test_the_boxes_beside_the_camera_are_seen_whole(beside):
    """A box that reaches behind the camera plane projects to the cut hull, not to nothing."""
    scene, boxes = beside
    camera = Camera()
    frame = camera.render(scene, (0.0, 0.0, 0.0), only=boxes)
    _cast_everything(camera)
    full = camera.render(scene, (0.0, 0.0, 0.0), only=boxes)
    for iid in boxes[:2]:
        assert (full.ids == iid).sum() > 100  # the test does look at a box beside the camera
        assert np.array_equal(frame.ids == iid, full.ids == iid)


def test_the_detector_reports_the_same_from_a_culled_frame(beside):
    scene, boxes = beside
    catalog = {iid: ("box", ("box", "crate")) for iid in boxes}
    catalog |= {i: ("person", ("person",)) for i, inst in scene.instances.items() if inst.dynamic}
    camera = Camera()
    detector = Detector(catalog, DetectorConfig(fp_per_frame=1.0), camera)
    for yaw in (0.0, 0.4, np.pi / 2):
        a = detector.detect(camera.render(scene, (0.0, 0.0, yaw), only=boxes), scene, np.random.default_rng(3))
        b = detector.detect(camera.render(scene, (0.0, 0.0, yaw)), scene, np.random.default_rng(3))
        assert len(a.message.detections) == len(b.message.detections)
        for x, y in zip(a.message.detections, b.message.detections, strict=True):
            assert (x.label, x.score, x.box) == (y.label, y.score, y.box)
            assert np.array_equal(x.mask, y.mask)
        assert [v.instance_id for v in a.visible] == [v.instance_id for v in b.visible]
        assert len(a.visible) >= 2
