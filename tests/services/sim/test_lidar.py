import math

import numpy as np
import pytest
from shapely.geometry import Polygon, box

from services.sim.scene import GROUND_ID, Scene, transform
from services.sim.sensors import Lidar, LidarConfig
from shared.messages import PointCloud

# A room x in [-6, 4], y in [-3, 5] (robot at the origin, off centre), 3 m walls, no ceiling.
ROOM = (-6.0, -3.0, 4.0, 5.0)


def room_scene() -> tuple[Scene, int]:
    walls = Polygon(box(-7.0, -4.0, 5.0, 6.0).exterior.coords, holes=[box(*ROOM).exterior.coords])
    scene = Scene()
    return scene, scene.add_extruded_polygon(walls, 3.0, key="room")


def wall_distance(azimuth: np.ndarray) -> np.ndarray:
    """Horizontal distance from the origin to the room's walls along map azimuths."""
    c, s = np.cos(azimuth), np.sin(azimuth)
    xmin, ymin, xmax, ymax = ROOM
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, xmax / c, xmin / c)
        ty = np.where(s > 0, ymax / s, ymin / s)
    return np.minimum(np.where(tx > 0, tx, np.inf), np.where(ty > 0, ty, np.inf))


LEVEL = dict(channels=31, horizontal=720, vertical_fov_deg=(-15.0, 15.0))  # ring 15 is level


def test_ray_directions_are_computed_once_unit_and_cover_the_fov():
    lidar = Lidar(LidarConfig())
    d = lidar.directions
    assert d.shape == (32 * 1024, 3)
    assert np.linalg.norm(d, axis=1) == pytest.approx(1.0)
    elevation = np.degrees(np.arcsin(d[:, 2]))
    assert elevation.min() == pytest.approx(-25.0) and elevation.max() == pytest.approx(15.0)
    assert np.unique(lidar.ring).size == 32 and np.unique(lidar.column).size == 1024


def test_level_channel_sees_the_room_walls_at_their_analytic_distance():
    scene, room = room_scene()
    lidar = Lidar(LidarConfig(**LEVEL, range_noise_std=0.02, dropout=0.0))
    scan = lidar.scan(scene, (0.0, 0.0, 0.0), np.random.default_rng(1))
    level = np.abs(scan.points[:, 2]) < 1e-4
    assert level.sum() == 720  # the whole level ring came back
    p = scan.points[level]
    residual = np.linalg.norm(p, axis=1) - wall_distance(np.arctan2(p[:, 1], p[:, 0]))
    # residual is the measured range's noise; the level ray's azimuth is recomputed from the
    # noisy point, which does not change it (noise is along the ray)
    assert abs(residual.mean()) < 0.005
    assert residual.std() == pytest.approx(0.02, rel=0.15)
    assert np.abs(residual).max() < 0.1
    assert (scan.instance_ids[level] == room).all()
    # rays going down hit the floor 1 m below the sensor
    floor = scan.instance_ids == GROUND_ID
    assert floor.sum() > 0 and scan.points[floor, 2] == pytest.approx(-1.0, abs=0.1)


def test_output_is_in_the_sensor_frame_and_turns_with_the_robot():
    scene, _ = room_scene()
    lidar = Lidar(LidarConfig(**LEVEL, range_noise_std=0.0, dropout=0.0))
    rng = np.random.default_rng(2)
    ahead = (lidar.ring == 15) & (lidar.column == 360)  # azimuth 0, elevation 0
    assert lidar.directions[ahead][0] == pytest.approx([1, 0, 0])
    for yaw, expected in ((0.0, 4.0), (math.pi / 2, 5.0), (math.pi, 6.0), (-math.pi / 2, 3.0)):
        scan = lidar.scan(scene, (0.0, 0.0, yaw), rng)
        forward = scan.points[
            (np.abs(scan.points[:, 1]) < 1e-3) & (np.abs(scan.points[:, 2]) < 1e-3)
        ]
        forward = forward[forward[:, 0] > 0]
        assert forward[:, 0] == pytest.approx([expected], abs=1e-3)
        # back in the map frame, every point lies on a wall or on the floor
        T = transform(yaw=yaw) @ lidar.config.T_base_lidar
        world = scan.points @ T[:3, :3].T + T[:3, 3]
        xmin, ymin, xmax, ymax = ROOM
        on_surface = (
            (np.abs(world[:, 0] - xmin) < 1e-3)
            | (np.abs(world[:, 0] - xmax) < 1e-3)
            | (np.abs(world[:, 1] - ymin) < 1e-3)
            | (np.abs(world[:, 1] - ymax) < 1e-3)
            | (np.abs(world[:, 2]) < 1e-3)
        )
        assert on_surface.all()


def test_robot_position_and_mount_height_move_the_sensor():
    scene = Scene()
    wall = scene.add_box((10.0, 0.0, 5.0), (1.0, 50.0, 10.0))
    config = LidarConfig(
        **LEVEL, range_noise_std=0.0, dropout=0.0, T_base_lidar=transform(x=0.5, z=2.0)
    )
    scan = Lidar(config).scan(scene, (3.0, 1.0, 0.0), np.random.default_rng(0))
    level = (np.abs(scan.points[:, 2]) < 1e-4) & (scan.instance_ids == wall)
    # the sensor is at x = 3.5: the wall face at x = 9.5 is 6 m ahead
    assert scan.points[level, 0].min() == pytest.approx(6.0, abs=1e-3)
    floor = scan.instance_ids == GROUND_ID
    assert scan.points[floor, 2] == pytest.approx(-2.0, abs=1e-3)


def test_dropout_rate_matches_its_configuration():
    scene, _ = room_scene()
    base = dict(channels=16, horizontal=1024, vertical_fov_deg=(-25.0, 0.0), range_noise_std=0.0)
    full = Lidar(LidarConfig(**base, dropout=0.0)).scan(scene, (0, 0, 0), np.random.default_rng(3))
    assert len(full.points) == 16 * 1024  # downward-looking rays in a room: every ray hits
    for dropout in (0.01, 0.2):
        scan = Lidar(LidarConfig(**base, dropout=dropout)).scan(
            scene, (0, 0, 0), np.random.default_rng(4)
        )
        n = len(full.points)
        expected = n * (1 - dropout)
        assert abs(len(scan.points) - expected) < 4 * math.sqrt(n * dropout * (1 - dropout))


def test_max_and_min_range_are_honoured():
    scene = Scene(ground=False)
    near = scene.add_box((0.2, 0.0, 1.0), (0.05, 0.3, 0.3))  # 0.175-0.32 m: under min_range
    mid = scene.add_cylinder((0.0, 20.0), 1.0, 3.0)  # 19 m
    far = scene.add_cylinder((-40.0, 0.0), 1.0, 3.0)  # 39 m
    lidar = Lidar(
        LidarConfig(**LEVEL, max_range=30.0, min_range=0.5, range_noise_std=0.05, dropout=0.0)
    )
    scan = lidar.scan(scene, (0, 0, 0), np.random.default_rng(5))
    norms = np.linalg.norm(scan.points, axis=1)
    assert norms.max() <= 30.0 and norms.min() >= 0.5
    assert mid in scan.instance_ids
    assert far not in scan.instance_ids and near not in scan.instance_ids
    level = (scan.instance_ids == mid) & (np.abs(scan.points[:, 2]) < 1e-4)
    north = np.argmin(np.abs(scan.points[level, 0]))  # the level ray at azimuth 90°
    assert norms[level][north] == pytest.approx(19.0, abs=0.2)


def test_intensity_is_brighter_head_on_and_dimmer_far():
    scene, room = room_scene()
    lidar = Lidar(LidarConfig(**LEVEL, range_noise_std=0.0, dropout=0.0))
    scan = lidar.scan(scene, (0, 0, 0), np.random.default_rng(6))
    assert (
        scan.intensity.dtype == np.float32
        and (scan.intensity >= 0).all()
        and (scan.intensity <= 1).all()
    )
    level = np.abs(scan.points[:, 2]) < 1e-4
    p, intensity = scan.points[level], scan.intensity[level]
    head_on = np.argmin(np.abs(np.arctan2(p[:, 1], p[:, 0])))  # straight at the east wall, 4 m
    assert intensity[head_on] == pytest.approx(math.exp(-4.0 / 150.0), abs=1e-3)
    grazing = np.abs(np.arctan2(p[:, 1], p[:, 0]) - math.radians(50)) < math.radians(0.5)
    # at 50° azimuth the ray meets the east wall at 4 / cos 50° = 6.2 m, 50° off its normal
    assert intensity[grazing].max() < intensity[head_on]


def test_same_seed_same_scan_and_message():
    scene, _ = room_scene()
    lidar = Lidar(LidarConfig(channels=8, horizontal=256))
    a = lidar.scan(scene, (0.5, -0.5, 0.3), np.random.default_rng(9))
    b = lidar.scan(scene, (0.5, -0.5, 0.3), np.random.default_rng(9))
    c = lidar.scan(scene, (0.5, -0.5, 0.3), np.random.default_rng(10))
    assert np.array_equal(a.points, b.points) and np.array_equal(a.instance_ids, b.instance_ids)
    assert not np.array_equal(a.points, c.points)
    message = a.to_message(stamp=12.5)
    assert isinstance(message, PointCloud) and message.frame == "lidar" and message.stamp == 12.5
    assert message.points.dtype == np.float32 and message.points.shape == a.points.shape


def test_config_is_validated():
    with pytest.raises(ValueError):
        LidarConfig(dropout=1.0)
    with pytest.raises(ValueError):
        LidarConfig(vertical_fov_deg=(10.0, -10.0))
    with pytest.raises(ValueError):
        LidarConfig(min_range=70.0)
    with pytest.raises(ValueError):
        LidarConfig(T_base_lidar=np.eye(3))
