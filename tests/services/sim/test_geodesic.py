import math

import pytest
import shapely

from services.sim.geodesic import free_space_path_m
from services.sim.scoring import StaticObstacles

RADIUS = 0.35


def obstacles(*geoms):
    return StaticObstacles(list(range(len(geoms))), list(geoms))


def test_on_open_ground_it_is_the_straight_line():
    assert free_space_path_m(None, (0, 0), (30, 40), RADIUS) == pytest.approx(50.0, abs=1e-6)
    far = obstacles(shapely.box(100, 100, 120, 120))
    assert free_space_path_m(far, (0, 0), (30, 40), RADIUS) == pytest.approx(50.0, abs=1e-6)


def test_a_wall_across_the_way_is_gone_round_at_the_robots_radius():
    # a wall 0.4 m thick from y = -10 to 10 at x = 20; the straight way (0,0)-(40,0) crosses it
    wall = obstacles(shapely.box(19.8, -10, 20.2, 10))
    length = free_space_path_m(wall, (0, 0), (40, 0), RADIUS)
    # round an end: two legs to the corner grown by the radius
    exact = 2 * math.hypot(20 - 0.2 - RADIUS, 10 + RADIUS) + 0.4 + 2 * RADIUS
    assert exact * 0.99 < length < exact * 1.03, (length, exact)


def test_a_gap_narrower_than_the_robot_is_not_a_way():
    # two blocks 0.5 m apart: a 0.7 m robot cannot pass between them, a 0.3 m one can
    blocks = obstacles(shapely.box(19, -15, 21, -0.25), shapely.box(19, 0.25, 21, 15))
    narrow = free_space_path_m(blocks, (0, 0), (40, 0), RADIUS)
    thin = free_space_path_m(blocks, (0, 0), (40, 0), 0.1)
    assert thin == pytest.approx(40.0, abs=0.5)
    assert narrow == pytest.approx(2 * math.hypot(19 - RADIUS, 15 + RADIUS) + 2 + 2 * RADIUS, rel=0.03)


def test_a_target_inside_an_obstacle_is_reached_at_its_nearest_free_point():
    # a 2 m box round the target: the way ends at its side, the radius off
    box = obstacles(shapely.box(29, -1, 31, 1))
    length = free_space_path_m(box, (0, 0), (30, 0), RADIUS)
    assert length == pytest.approx(29 - RADIUS, abs=0.3)


def test_a_target_fenced_in_has_no_way_inside_the_box():
    ring = shapely.box(20, -10, 40, 10).difference(shapely.box(20.5, -9.5, 39.5, 9.5))
    assert free_space_path_m(obstacles(ring), (0, 0), (30, 0), RADIUS) is None
    # a courtyard is open ground: from inside it to inside it is a straight line
    courtyard = obstacles(shapely.Polygon(shapely.box(20, -10, 40, 10).exterior, [shapely.box(22, -8, 38, 8).exterior.coords]))
    assert free_space_path_m(courtyard, (25, 0), (35, 0), RADIUS) == pytest.approx(10.0, abs=1e-6)


def test_the_walking_route_widens_the_box_searched():
    # a long wall that only a route far to the north gets round: within 20 m of the two
    # points there is no way; with the route's polyline given there is
    wall = obstacles(shapely.box(19.8, -200, 20.2, 60))
    assert free_space_path_m(wall, (0, 0), (40, 0), RADIUS) is None
    via = [(0, 0), (0, 70), (40, 70), (40, 0)]
    length = free_space_path_m(wall, (0, 0), (40, 0), RADIUS, via=via)
    assert length == pytest.approx(2 * math.hypot(19.45, 60.35) + 1.1, rel=0.03)


def test_a_building_target_is_reached_at_its_outline():
    # the target is the centre of a 20 m building: the way ends beside its near wall
    building = shapely.box(20, -10, 40, 10)
    length = free_space_path_m(obstacles(building), (0, 0), (30, 0), RADIUS, target_area=building)
    assert length == pytest.approx(20 - RADIUS, abs=0.4)
    # from behind a wall, round it to the nearest side of the building
    wall = shapely.box(9.8, -15, 10.2, 15)
    round_wall = free_space_path_m(obstacles(building, wall), (0, 0), (30, 0), RADIUS, target_area=building)
    # to the wall's end grown by the radius, along it, then to the building's corner (20, 10)
    legs = math.hypot(9.45, 15.35) + 1.1 + math.hypot(20 - 10.55, 15.35 - 10)
    assert legs - 1.0 < round_wall < legs * 1.03
