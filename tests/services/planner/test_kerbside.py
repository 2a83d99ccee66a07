"""The route along a street shared with cars keeps to its side."""

from __future__ import annotations

import numpy as np
import shapely

from services.planner.kerbside import Kerbside, KerbsideConfig

ROAD = shapely.LineString([(-100.0, 0.0), (100.0, 0.0)])  # along x, through the origin


def straight(x0: float, x1: float, y: float = 0.0) -> np.ndarray:
    return np.array([(x0, y), (x1, y)])


def lateral(points: np.ndarray) -> np.ndarray:
    return points[:, 1]


def test_a_walk_down_the_road_moves_to_the_right_of_the_way_it_goes_and_eases_in_and_out():
    kerb = Kerbside([ROAD], [])
    east = kerb(straight(-30.0, 30.0))
    c = kerb.config
    assert np.allclose(east[0], (-30.0, 0.0)) and np.allclose(east[-1], (30.0, 0.0))  # the robot and the goal stay
    middle = np.abs(east[:, 0]) < 15.0
    assert np.allclose(lateral(east)[middle], -c.side_m)  # heading +x: its right is -y
    steps = np.abs(np.diff(lateral(east))) / np.maximum(np.hypot(*np.diff(east, axis=0).T), 1e-9)
    assert steps.max() <= c.side_m / c.ramp_m + 1e-6  # no sideways step
    west = kerb(straight(30.0, -30.0))
    assert np.allclose(lateral(west)[np.abs(west[:, 0]) < 15.0], c.side_m)  # heading -x: its right is +y


def test_crossings_short_stretches_and_paths_off_the_road_are_left_as_they_are():
    kerb = Kerbside([ROAD], [])
    across = np.array([(0.0, -20.0), (0.0, 20.0)])
    assert np.allclose(kerb(across), across)
    aside = straight(-30.0, 30.0, y=6.0)  # a sidewalk of its own, 6 m off the road
    assert np.allclose(kerb(aside), aside)
    corner = np.array([(0.0, -20.0), (0.0, 0.0), (5.0, 0.0), (5.0, 20.0)])  # 5 m along it, then on across
    assert np.allclose(kerb(corner), corner)


def test_a_building_at_the_side_leaves_room_or_keeps_the_route_in_the_road():
    wall_close = shapely.box(-50.0, -2.0, 50.0, -1.0)  # 1 m to the right: no room at all
    kerb = Kerbside([ROAD], [wall_close])
    route = straight(-30.0, 30.0)
    assert np.allclose(lateral(kerb(route)), 0.0)
    wall_near = shapely.box(-50.0, -4.0, 50.0, -3.3)  # room for less than the full offset
    moved = Kerbside([ROAD], [wall_near])(route)
    deepest = lateral(moved).min()
    assert -2.5 < deepest <= -1.5
    assert shapely.LineString(moved).distance(wall_near) >= KerbsideConfig().clearance_m - 1e-6


def test_switched_off_the_route_is_the_routers():
    route = straight(-30.0, 30.0)
    assert np.allclose(Kerbside([ROAD], [], KerbsideConfig(enabled=False))(route), route)


def test_the_roads_near_a_point_say_which_way_they_run():
    north = shapely.LineString([(20.0, -50.0), (20.0, 50.0)])
    kerb = Kerbside([ROAD, north], [])
    (d,) = kerb.road_directions(-40.0, 1.0, 1.75)
    assert np.allclose(d, (1.0, 0.0))
    at_the_junction = kerb.road_directions(20.5, 0.5, 1.75)
    assert sorted(np.round(at_the_junction, 6).tolist()) == [[0.0, 1.0], [1.0, 0.0]]
    assert kerb.road_directions(-40.0, 5.0, 1.75) == []  # off every road
    assert Kerbside([], []).road_directions(0.0, 0.0, 1.75) == []
