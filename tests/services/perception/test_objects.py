"""Lifting 2D detections into the map: projection, mask selection, bleed rejection, the box."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest

from services.perception.objects import LocalizerConfig, depth_clusters, locate, project
from services.sim.agents import CrowdConfig
from services.sim.core import Simulation, SimulationConfig
from services.sim.robot import RobotState
from services.sim.scene import Scene
from services.sim.sensors.camera import Camera
from services.sim.sensors.lidar import Lidar
from shared.geometry import fit_box, planar_transform
from shared.messages import Detection2D
from shared.world import load_world
from tests.campus import CAMPUS, campus_file  # noqa: F401  (fixture)


def test_fit_box_recovers_a_rotated_rectangle():
    rng = np.random.default_rng(0)
    local = np.column_stack([rng.uniform(-2, 2, 500), rng.uniform(-0.5, 0.5, 500), rng.uniform(0, 1.5, 500)])
    yaw = 0.7
    T = planar_transform(3.0, -1.0, yaw)
    box = fit_box(local @ T[:3, :3].T + T[:3, 3])
    assert box.center[0] == pytest.approx(3.0, abs=0.05) and box.center[1] == pytest.approx(-1.0, abs=0.05)
    assert box.size[0] == pytest.approx(4.0, abs=0.1) and box.size[1] == pytest.approx(1.0, abs=0.1)
    assert box.yaw == pytest.approx(yaw, abs=0.02)


def test_fit_box_of_one_flat_face_or_one_point_still_has_a_size():
    face = np.column_stack([np.linspace(0, 2, 20), np.full(20, 5.0), np.linspace(0, 1, 20)])
    box = fit_box(face)
    assert box.size[0] == pytest.approx(2.0, abs=1e-6) and box.size[1] == pytest.approx(0.05)
    assert abs(box.yaw) < 1e-6
    single = fit_box(np.array([[1.0, 2.0, 0.5]]))
    assert single.center == pytest.approx((1.0, 2.0, 0.5)) and min(single.size) > 0


def test_fit_box_refuses_no_points():
    with pytest.raises(ValueError):
        fit_box(np.zeros((0, 3)))


def test_depth_clusters_split_at_jumps_that_grow_with_range():
    depth = np.array([10.0, 10.2, 10.1, 14.0, 14.3, 30.0, 31.0])
    clusters = depth_clusters(depth, LocalizerConfig(depth_gap_m=0.6, depth_gap_ratio=0.04))
    # 14.3 → 30 splits; 30 → 31 is within 0.6 + 0.04·30 = 1.8
    assert [sorted(depth[c].tolist()) for c in clusters] == [[10.0, 10.1, 10.2], [14.0, 14.3], [30.0, 31.0]]


@pytest.fixture
def wall_and_box():
    """A 1 m cube 8 m ahead of the sensor, a wall 6 m behind it; a person-sized post 4 m ahead
    partly in front of the cube."""
    scene = Scene((-50, -50, 50, 50))
    scene.add_extruded_polygon(np.array([[14, -20], [15, -20], [15, 20], [14, 20]]), 6.0, ("wall", 0))
    cube = scene.add_box((8.0, 0.0, 0.0), (1.0, 1.0, 1.0), 0.0, ("object", "cube"))
    scene.commit()
    lidar, camera = Lidar(), Camera()
    pose = (0.0, 0.0, 0.0)
    scan = lidar.scan(scene, pose, np.random.default_rng(1))
    frame = camera.render(scene, pose)
    return scene, lidar, camera, pose, scan, frame, cube


def test_points_project_onto_the_pixels_of_what_they_hit(wall_and_box):
    scene, lidar, camera, pose, scan, frame, cube = wall_and_box
    proj = project(scan.points, camera.info(), LocalizerConfig())
    hit_ids = frame.ids[proj.v, proj.u]
    assert len(proj.index) > 100
    # the depth image and the LiDAR range agree where a point lands (within a pixel's slop)
    depth_at = frame.depth[proj.v, proj.u]
    finite = np.isfinite(depth_at) & (hit_ids != 0)
    z_cam = (scan.points[proj.index] @ camera.T_camera_lidar[:3, :3].T + camera.T_camera_lidar[:3, 3])[:, 2]
    close = np.abs(z_cam[finite] - depth_at[finite]) < 0.5
    assert close.mean() > 0.9, close.mean()
    # and the points that hit the cube land on the cube's pixels
    on_cube = scan.instance_ids[proj.index] == cube
    assert on_cube.sum() > 10 and (hit_ids[on_cube] == cube).mean() > 0.8


def test_a_mask_that_bleeds_onto_the_wall_still_gives_the_cube(wall_and_box):
    scene, lidar, camera, pose, scan, frame, cube = wall_and_box
    mask = frame.ids == cube
    assert mask.any()
    # dilate by 4 px in every direction: the edges now cover the wall behind
    bled = mask.copy()
    for shift in range(1, 5):
        for axis in (0, 1):
            bled |= np.roll(mask, shift, axis) | np.roll(mask, -shift, axis)
    vs, us = np.nonzero(bled)
    det = Detection2D(label="box", score=0.9, box=(us.min(), vs.min(), us.max() + 1, vs.max() + 1), mask=bled)
    T_map_lidar = lidar.pose_in_map(pose)
    [obj] = locate([det], scan.points, camera.info(), T_map_lidar, ground_z=0.0)
    assert obj.rejected > 0  # the wall points were there and were dropped
    x, y, _ = obj.box.center
    # the LiDAR sees the cube's front face at x = 7.5 m: the centre is within half its depth
    assert 7.4 < x < 8.1 and abs(y) < 0.2, obj.box
    assert obj.box.size[2] < 1.2


def test_without_a_mask_the_box_is_used_and_detections_without_points_are_skipped(wall_and_box):
    scene, lidar, camera, pose, scan, frame, cube = wall_and_box
    vs, us = np.nonzero(frame.ids == cube)
    boxed = Detection2D(label="box", score=0.9, box=(us.min(), vs.min(), us.max() + 1, vs.max() + 1))
    in_the_sky = Detection2D(label="kite", score=0.5, box=(150.0, 0.0, 170.0, 5.0))
    located = locate([boxed, in_the_sky], scan.points, camera.info(), lidar.pose_in_map(pose), ground_z=0.0)
    assert [o.detection.label for o in located] == ["box"]
    assert 7.4 < located[0].box.center[0] < 8.1


def test_ego_motion_between_the_sweep_and_the_image_is_compensated(wall_and_box):
    scene, lidar, camera, pose, scan, frame, cube = wall_and_box
    # the image was taken after the robot turned 0.2 rad left: the cube sits right of centre
    turned = (0.0, 0.0, 0.2)
    frame2 = camera.render(scene, turned)
    vs, us = np.nonzero(frame2.ids == cube)
    det = Detection2D(label="box", score=0.9, box=(us.min(), vs.min(), us.max() + 1, vs.max() + 1), mask=frame2.ids == cube)
    located = locate([det], scan.points, camera.info(), lidar.pose_in_map(pose), ground_z=0.0,
                     T_map_lidar_at_image=lidar.pose_in_map(turned))
    assert len(located) == 1 and abs(located[0].box.center[1]) < 0.2
    stale = locate([det], scan.points, camera.info(), lidar.pose_in_map(pose), ground_z=0.0)
    assert not stale or abs(stale[0].box.center[1]) > 0.5 or stale[0].points < located[0].points


def test_objects_along_a_drive_are_placed_within_a_metre_of_the_truth(campus_file):  # noqa: F811
    """With the true pose (ego error is tested apart): ≥ 90 % of the objects seen for at
    least 1 s are within 1.0 m (median of their observations)."""
    world = load_world(campus_file, seed=0, synthetic_density=10.0, origin=(CAMPUS.lat0, CAMPUS.lon0))
    sim = Simulation(world, SimulationConfig(crowd=CrowdConfig(pedestrians=6, vehicles=1, quasi_static=2)),
                     seed=2, start=RobotState(-45.0, -20.0, 0.0, 0.0, 0.0))
    truth = {("object", o.id): o for o in world.objects}
    by_object: dict[str, list[tuple[float, float]]] = defaultdict(list)
    stamps: dict[str, list[float]] = defaultdict(list)
    for _ in range(400):  # 40 s east along the walk at 1.5 m/s
        out = sim.step(1.5, 0.0)
        det = out.messages["camera_detections"]
        lidar = out.messages["lidar"]
        p = out.truth_robot.pose
        T_map_lidar = planar_transform(p.x, p.y, p.yaw) @ sim.config.lidar.T_base_lidar
        located = locate(det.detections, lidar.points, sim.camera.info(), T_map_lidar, ground_z=0.0)
        index = {id(d): k for k, d in enumerate(det.detections)}
        for obj in located:
            t = out.detection_truth[index[id(obj.detection)]]
            if t.instance_id is None:
                continue
            key = sim.scene.instance(t.instance_id).key
            if key in truth:
                by_object[key[1]].append(obj.box.center[:2])
                stamps[key[1]].append(out.stamp)
    seen_long = [oid for oid, s in stamps.items() if max(s) - min(s) >= 1.0]
    assert len(seen_long) >= 5, f"only {len(seen_long)} objects seen for 1 s"
    errors = {}
    for oid in seen_long:
        o = truth[("object", oid)]
        median = np.median(np.asarray(by_object[oid]), axis=0)
        errors[oid] = math.hypot(median[0] - o.position[0], median[1] - o.position[1])
    within = np.mean([e <= 1.0 for e in errors.values()])
    print(f"{len(errors)} objects seen >= 1 s; errors (m): {sorted(round(e, 2) for e in errors.values())}")
    assert within >= 0.9, sorted(errors.values())
