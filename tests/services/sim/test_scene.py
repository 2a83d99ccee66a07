import math

import numpy as np
import pytest
from shapely.geometry import Polygon

from services.sim.scene import GROUND_ID, NO_HIT, Scene, pose_to_matrix, transform

EAST = np.array([[1.0, 0.0, 0.0]])


def ray(origin, direction, scene):
    d = np.asarray(direction, float)
    t, ids = scene.cast(np.asarray(origin, float), (d / np.linalg.norm(d))[None])
    return float(t[0]), int(ids[0])


def test_range_to_a_box_face_and_to_a_rotated_box_corner():
    scene = Scene()
    a = scene.add_box((10.0, 0.0, 1.0), (2.0, 2.0, 2.0), key="crate")
    b = scene.add_box((0.0, 10.0, 1.0), (2.0, 2.0, 2.0), yaw=math.pi / 4, key="kiosk")
    t, iid = ray((0, 0, 1), (1, 0, 0), scene)
    assert t == pytest.approx(9.0, abs=1e-4) and iid == a
    t, iid = ray((0, 0, 1), (0, 1, 0), scene)  # the diamond's corner points at us
    assert t == pytest.approx(10.0 - math.sqrt(2.0), abs=1e-4) and iid == b
    t, iid = ray((10.0, 0.0, 5.0), (0, 0, -1), scene)  # onto the top face
    assert t == pytest.approx(3.0, abs=1e-4) and iid == a
    assert scene.instance(a).kind == "box" and scene.instance(a).key == "crate"
    assert scene.ids_for_key("kiosk") == [b]


def test_box_given_in_xy_rests_on_the_ground():
    scene = Scene(ground_z=0.5)
    iid = scene.add_box((5.0, 0.0), (1.0, 1.0, 2.0))
    assert ray((5.0, 0.0, 10.0), (0, 0, -1), scene) == (pytest.approx(7.5, abs=1e-4), iid)
    assert ray((4.0, 0.0, 2.4), (1, 0, 0), scene) == (pytest.approx(0.5, abs=1e-4), iid)
    assert ray((4.0, 0.0, 2.6), (1, 0, 0), scene)[1] == NO_HIT  # over its top (z 2.5)


def test_extruded_square_walls_roof_and_height():
    scene = Scene()
    square = np.array([[20.0, -5.0], [30.0, -5.0], [30.0, 5.0], [20.0, 5.0]])
    iid = scene.add_extruded_polygon(square, 10.0, key="hall")
    t, hit = ray((0, 0, 2), (1, 0, 0), scene)
    assert t == pytest.approx(20.0, abs=1e-4) and hit == iid
    # 30° up from z = 2 m: the wall is hit at 20 m horizontally, at z = 2 + 20 tan 30° = 13.5 m,
    # above the roof, so the ray passes over: nothing behind, it escapes
    assert ray((0, 0, 2), (math.cos(math.pi / 6), 0, math.sin(math.pi / 6)), scene)[1] == NO_HIT
    e = math.atan2(5.0, 20.0)  # just under the roof edge (z = 2 + 5 = 7)
    t, hit = ray((0, 0, 2), (math.cos(e), 0, math.sin(e)), scene)
    assert t == pytest.approx(math.hypot(20.0, 5.0), abs=1e-3) and hit == iid
    t, hit = ray((25.0, 1.0, 30.0), (0, 0, -1), scene)  # onto the roof
    assert t == pytest.approx(20.0, abs=1e-4) and hit == iid
    assert scene.instance(iid).kind == "polygon"


def test_courtyard_hole_and_concave_footprint():
    scene = Scene()
    ring = Polygon(
        [(-20, -20), (20, -20), (20, 20), (-20, 20)],
        holes=[[(-10, -10), (10, -10), (10, 10), (-10, 10)]],
    )
    iid = scene.add_extruded_polygon(ring, 8.0)
    assert ray((0, 0, 1), (1, 0, 0), scene) == (pytest.approx(10.0, abs=1e-4), iid)
    assert ray((0, 0, 20), (0, 0, -1), scene) == (pytest.approx(20.0, abs=1e-4), GROUND_ID)
    assert ray((15, 0, 20), (0, 0, -1), scene) == (pytest.approx(12.0, abs=1e-4), iid)
    # an L: the roof triangulation must not cover the notch
    ell = np.array([[40, 0], [60, 0], [60, 10], [50, 10], [50, 20], [40, 20]], float)
    el = scene.add_extruded_polygon(ell, 5.0)
    assert ray((55, 15, 20), (0, 0, -1), scene) == (pytest.approx(20.0, abs=1e-4), GROUND_ID)
    assert ray((45, 15, 20), (0, 0, -1), scene) == (pytest.approx(15.0, abs=1e-4), el)


def test_cylinder_ranges_match_the_analytic_circle():
    scene = Scene()
    radius = 0.5
    iid = scene.add_cylinder((5.0, 0.0), radius, 2.0, key="pole", segments=32)
    for offset in (0.0, 0.1, 0.2, 0.3, 0.4):
        t, hit = ray((0, offset, 1), (1, 0, 0), scene)
        assert hit == iid
        assert t == pytest.approx(5.0 - math.sqrt(radius**2 - offset**2), abs=0.01 * radius + 0.005)
    assert ray((0, 0.6, 1), (1, 0, 0), scene)[1] == NO_HIT  # beside it
    assert ray((0, 0, 2.5), (1, 0, 0), scene)[1] == NO_HIT  # above it
    assert ray((5.0, 0.0, 9.0), (0, 0, -1), scene) == (pytest.approx(7.0, abs=1e-4), iid)


def test_misses_are_inf_and_no_hit_the_ground_is_id_0_within_its_bounds():
    scene = Scene(bounds=(-50, -50, 50, 50))
    scene.add_box((10.0, 0.0, 1.0), (1, 1, 1))
    t, ids = scene.cast(np.array([0, 0, 1.0]), np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]]))
    assert np.isinf(t).all() and (ids == NO_HIT).all()
    assert ray((0, 0, 1), (0, 0, -1), scene) == (pytest.approx(1.0, abs=1e-5), GROUND_ID)
    assert ray((60, 0, 1), (0, 0, -1), scene)[1] == NO_HIT  # off the ground's bounds
    assert Scene(ground=False).cast(np.array([0, 0, 1.0]), np.array([[0, 0, -1.0]]))[1][0] == NO_HIT
    assert scene.instance(GROUND_ID).kind == "ground"


def test_default_ground_covers_the_geometry_with_a_margin():
    scene = Scene(ground_margin=10.0)
    scene.add_box((100.0, 0.0), (2, 2, 2))
    assert scene.bounds == pytest.approx((-10.0, -11.0, 111.0, 11.0))
    assert ray((105, 0, 1), (0, 0, -1), scene)[1] == GROUND_ID
    assert ray((115, 0, 1), (0, 0, -1), scene)[1] == NO_HIT


def test_cast_keeps_the_leading_shape_and_takes_per_ray_origins():
    scene = Scene()
    iid = scene.add_box((10.0, 0.0, 1.0), (2, 20, 2))
    origins = np.array([[[0, 0, 1.0], [5, 0, 1.0]], [[8, 3, 1.0], [-2, -3, 1.0]]])
    directions = np.broadcast_to(EAST[0], (2, 2, 3))
    t, ids = scene.cast(origins, directions)
    assert t.shape == ids.shape == (2, 2)
    assert t == pytest.approx(np.array([[9.0, 4.0], [1.0, 11.0]]), abs=1e-4)
    assert (ids == iid).all() and ids.dtype == np.int32 and t.dtype == np.float32


def test_normals_of_the_hit_faces():
    scene = Scene()
    scene.add_box((10.0, 0.0, 1.0), (2, 2, 2))
    _, _, normals = scene.cast_with_normals(
        np.array([0, 0, 1.0]), np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 0, 1.0]])
    )
    assert np.abs(normals[0]) == pytest.approx([1, 0, 0], abs=1e-5)  # the box's west face
    assert np.abs(normals[1]) == pytest.approx([0, 0, 1], abs=1e-5)  # the ground
    assert (normals[2] == 0).all()  # a miss


def test_a_mover_moved_between_ticks_changes_the_hit():
    scene = Scene()
    wall = scene.add_box((20.0, 0.0, 2.0), (1, 40, 4), key="wall")
    person = scene.add_mover_cylinder(0.3, 1.8, key=("person", 7), segments=32)
    assert ray((0, 0, 1), (1, 0, 0), scene) == (pytest.approx(19.5, abs=1e-4), wall)  # not placed
    scene.set_mover_pose(person, 5.0, 0.0)
    t, hit = ray((0, 0, 1), (1, 0, 0), scene)
    assert hit == person and t == pytest.approx(4.7, abs=0.005)
    scene.set_mover_pose(person, 8.0, 0.25, yaw=1.0)  # next tick
    t, hit = ray((0, 0, 1), (1, 0, 0), scene)
    assert hit == person and t == pytest.approx(8.0 - math.sqrt(0.3**2 - 0.25**2), abs=0.01)
    scene.set_mover_poses({person: (8.0, 3.0, 0.0)})  # out of the ray's way
    assert ray((0, 0, 1), (1, 0, 0), scene)[1] == wall
    scene.set_mover_pose(person, 25.0, 0.0)  # behind the wall: the nearer hit wins
    assert ray((0, 0, 1), (1, 0, 0), scene)[1] == wall
    scene.set_mover_poses({person: None})
    assert scene.mover_pose(person) is None and scene.vertices(person) is None
    assert scene.instance(person).dynamic and scene.instance(person).key == ("person", 7)
    assert scene.static_builds == 1  # movers never rebuilt the town


def test_box_movers_turn_with_their_yaw_and_can_be_removed():
    scene = Scene()
    car = scene.add_mover_box((4.0, 2.0, 1.5), key="car")
    scene.set_mover_pose(car, 10.0, 0.0, yaw=0.0)
    assert ray((0, 0, 1), (1, 0, 0), scene) == (pytest.approx(8.0, abs=1e-4), car)
    scene.set_mover_pose(car, 10.0, 0.0, yaw=math.pi / 2)  # now side-on: 1 m half width
    assert ray((0, 0, 1), (1, 0, 0), scene) == (pytest.approx(9.0, abs=1e-4), car)
    assert ray((0, 0, 1.6), (1, 0, 0), scene)[1] == NO_HIT  # over its roof (1.5 m)
    other = scene.add_mover_cylinder(0.3, 1.8)
    scene.set_mover_pose(other, 5.0, 0.0)
    assert ray((0, 0, 1), (1, 0, 0), scene)[1] == other
    scene.remove(other)
    assert ray((0, 0, 1), (1, 0, 0), scene)[1] == car
    assert other not in scene.instances


def test_removing_static_geometry_rebuilds_and_ids_are_checked():
    scene = Scene()
    near = scene.add_box((5.0, 0.0, 1.0), (1, 1, 2), instance_id=42)
    far = scene.add_box((10.0, 0.0, 1.0), (1, 1, 2))
    assert far == 43
    assert ray((0, 0, 1), (1, 0, 0), scene)[1] == near
    scene.remove(near)
    assert ray((0, 0, 1), (1, 0, 0), scene)[1] == far
    assert scene.static_builds == 2
    with pytest.raises(ValueError):
        scene.add_box((0, 0, 1), (1, 1, 1), instance_id=far)
    with pytest.raises(ValueError):
        scene.add_box((0, 0, 1), (1, 1, 1), instance_id=GROUND_ID)
    with pytest.raises(KeyError):
        scene.remove(GROUND_ID)
    with pytest.raises(ValueError):
        scene.add_extruded_polygon([[0, 0], [1, 1]], 3.0)


def test_vertices_of_instances_in_the_map_frame():
    scene = Scene()
    box = scene.add_box((3.0, 4.0, 1.0), (2.0, 1.0, 2.0), yaw=math.pi / 2)
    v = scene.vertices(box)
    assert v.min(axis=0) == pytest.approx([2.5, 3.0, 0.0]) and v.max(axis=0) == pytest.approx(
        [3.5, 5.0, 2.0]
    )
    person = scene.add_mover_cylinder(0.3, 1.7)
    scene.set_mover_pose(person, -4.0, 2.0)
    v = scene.vertices(person)
    assert v.mean(axis=0)[:2] == pytest.approx([-4.0, 2.0], abs=1e-6)
    assert v[:, 2].min() == 0.0 and v[:, 2].max() == pytest.approx(1.7)


def test_pose_to_matrix_forms():
    T = pose_to_matrix((1.0, 2.0, math.pi / 2))
    assert T[:3, 3] == pytest.approx([1, 2, 0]) and T[:3, 0] == pytest.approx([0, 1, 0], abs=1e-12)
    assert pose_to_matrix((1.0, 2.0, 3.0, 0.0))[2, 3] == 3.0
    assert np.array_equal(pose_to_matrix(T), T)
    R = transform(roll=0.3, pitch=-0.2, yaw=1.1)[:3, :3]
    assert R @ R.T == pytest.approx(np.eye(3), abs=1e-12)
    with pytest.raises(ValueError):
        pose_to_matrix((1.0, 2.0))
