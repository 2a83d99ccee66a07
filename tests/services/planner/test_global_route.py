"""The global route: the footpath network's shortest paths (checked against networkx), the
driven trajectory when it joins robot and goal, the map otherwise, and blocked ways avoided."""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np
import pytest

from services.planner.global_route import (
    Approach,
    GlobalPlanner,
    MapRouter,
    TrajectoryRouter,
    polyline_length,
)
from shared.messages import GraphEdge, GraphNode, NodeKind, Vec3
from shared.world import load_world
from tests.campus import CAMPUS, write_campus


@pytest.fixture(scope="module")
def network(tmp_path_factory):
    world = load_world(write_campus(tmp_path_factory.mktemp("campus")), seed=0, synthetic_density=0,
                       origin=(CAMPUS.lat0, CAMPUS.lon0))
    return world.walk_network.largest_component()


def trail(points, start_id: int = 1):
    nodes = {f"ego/{start_id + i}": GraphNode(id=f"ego/{start_id + i}", kind=NodeKind.EGO, position=Vec3(x=x, y=y))
             for i, (x, y) in enumerate(points)}
    ids = list(nodes)
    edges = [GraphEdge(source=a, target=b, kind="ego_ego", weight=float(np.hypot(*np.subtract(points[i + 1], points[i]))))
             for i, (a, b) in enumerate(zip(ids, ids[1:], strict=False))]
    return nodes, edges


def test_map_routes_are_the_networks_shortest_paths(network):
    router = MapRouter(network)
    nodes = sorted(network.graph.nodes)
    xy = {n: (network.graph.nodes[n]["x"], network.graph.nodes[n]["y"]) for n in nodes}
    for u, v in itertools.islice(itertools.combinations(nodes, 2), 40):
        route = router.route(xy[u], xy[v])
        expected = nx.shortest_path_length(network.graph, u, v, weight="length_m")
        assert route is not None and route.source == "road_network"
        assert route.length_m == pytest.approx(expected, rel=1e-6, abs=1e-6)
        assert tuple(route.waypoints[0]) == pytest.approx(xy[u]) and tuple(route.waypoints[-1]) == pytest.approx(xy[v])


def test_the_trajectory_is_used_when_it_joins_robot_and_goal(network):
    # the robot drove east along the campus walk (y = -20) from x = -55 to 35
    nodes, edges = trail([(x, -20.0) for x in np.arange(-55.0, 36.0, 2.0)])
    planner = GlobalPlanner([TrajectoryRouter(nodes, edges), MapRouter(network)])
    route = planner.plan((-54.0, -19.0), (30.0, -21.0))
    assert route.source == "trajectory" and route.via[0] == "ego/1"
    assert route.length_m == pytest.approx(polyline_length(route.waypoints)) and 84.0 < route.length_m < 90.0
    # an object seen from the trail but standing 12 m off it: the trail leads to where it was seen from
    nodes["object/9"] = GraphNode(id="object/9", kind=NodeKind.OBJECT, position=Vec3(x=10.0, y=-8.0))
    seen = [*edges, GraphEdge(source="object/9", target="ego/33", kind="seen_from", weight=12.0)]
    route = GlobalPlanner([TrajectoryRouter(nodes, seen)]).plan((-54.0, -19.0), (10.0, -8.0), goal_node="object/9")
    assert route is not None and route.via[-1] == "ego/33"
    # a goal the trail never came near: the map
    route = planner.plan((-54.0, -19.0), (40.0, 29.0))
    assert route.source == "road_network"


def test_a_blocked_way_is_avoided(network):
    nodes, edges = trail([(x, -20.0) for x in np.arange(-55.0, 36.0, 2.0)])
    planner = GlobalPlanner([TrajectoryRouter(nodes, edges), MapRouter(network)])
    first = planner.plan((-54.0, -19.0), (30.0, -21.0))
    planner.block((0.0, -20.5), (0.0, -19.5))  # something across the walk at x = 0
    second = planner.plan((-54.0, -19.0), (30.0, -21.0))
    assert first.source == "trajectory" and second.source == "road_network"
    # and the map route goes around by the diagonal path (A-E-C), longer than straight along
    assert not any(abs(x) < 1.0 and abs(y + 20.0) < 1.0 for x, y in second.waypoints)
    assert second.length_m > first.length_m


def test_a_target_inside_a_building_is_approached_from_outside():
    import shapely

    hall = shapely.box(0.0, 0.0, 40.0, 30.0)
    annex = shapely.box(40.0, 0.0, 60.0, 30.0)  # shares the hall's east wall
    approach = Approach([hall, annex], margin_m=1.0)
    assert approach((-5.0, 5.0)) == ((-5.0, 5.0), False)  # outside: the target itself
    (x, y), moved = approach((20.0, 3.0))  # inside, nearest the south wall
    assert moved and abs(x - 20.0) < 1e-6 and abs(y + 1.0) < 1e-6
    (x, y), moved = approach((58.0, 15.0))  # inside the annex, nearest its east wall
    assert moved and abs(x - 61.0) < 1e-6 and not hall.contains(shapely.Point(x, y))
    (x, y), moved = approach((39.5, 15.0))  # next to the shared wall: not into the annex
    assert moved and not annex.buffer(0.5).contains(shapely.Point(x, y)) and not hall.contains(shapely.Point(x, y))
    # a building goal (its centre) approached from the robot's side: the north wall, not the
    # south one that is nearer the centre
    (x, y), moved = approach((20.0, 12.0), toward=(10.0, 50.0))
    assert moved and abs(x - 10.0) < 1e-6 and abs(y - 31.0) < 1e-6
    assert approach((-5.0, 5.0), toward=(10.0, 50.0)) == ((-5.0, 5.0), False)


def test_a_building_whose_centre_is_in_its_courtyard_is_approached_at_its_wall():
    import shapely

    # a U open to the north, as a station round its tracks: the centre (30, 17.5) is in the
    # courtyard, outside the outline
    station = shapely.Polygon([(0, 0), (60, 0), (60, 40), (45, 40), (45, 10), (15, 10), (15, 40), (0, 40)])
    centre = (station.centroid.x, station.centroid.y)
    assert not station.contains(shapely.Point(centre))
    approach = Approach([station], margin_m=1.0)
    (x, y), moved = approach(centre, toward=(30.0, -20.0))  # a building goal, the robot south of it
    assert moved and abs(x - 30.0) < 1e-6 and abs(y + 1.0) < 1e-6  # at its south wall
    assert approach(centre) == (centre, False)  # a thing standing in the courtyard is where it is
    # a spot beside one of its inner walls (a goal "on the north side" of it) is that spot
    assert approach((30.0, 30.0), toward=(30.0, -20.0)) == ((30.0, 30.0), False)


def test_a_trail_that_goes_the_long_way_round_gives_way_to_the_map(network):
    """The robot drove up the west side, across and down again (205 m); the campus walk joins
    the same two points in 85 m: the trail is passable, but not worth 2.4 times the walk."""
    loop = ([(-54.0, y) for y in np.arange(-20.0, 40.0, 2.0)] + [(x, 40.0) for x in np.arange(-54.0, 30.0, 2.0)]
            + [(30.0, y) for y in np.arange(40.0, -22.0, -2.0)])
    nodes, edges = trail(loop)
    trail_only = GlobalPlanner([TrajectoryRouter(nodes, edges)]).plan((-54.0, -19.0), (30.0, -21.0))
    assert trail_only.source == "trajectory" and trail_only.length_m > 200.0
    both = GlobalPlanner([TrajectoryRouter(nodes, edges), MapRouter(network)])
    route = both.plan((-54.0, -19.0), (30.0, -21.0))
    assert route.source == "road_network" and route.length_m < 100.0
    # a trail a little longer than the walk is still the trail's
    lenient = GlobalPlanner([TrajectoryRouter(nodes, edges), MapRouter(network)], max_detour=3.0)
    assert lenient.plan((-54.0, -19.0), (30.0, -21.0)).source == "trajectory"


def test_the_trail_is_taken_within_a_quarter_more_than_the_walk_and_ten_metres(network):
    """A trail up the west side to `top`, across and down, against the campus walk's 85 m."""
    def detour(top: float):
        loop = ([(-54.0, y) for y in np.arange(-20.0, top, 2.0)] + [(x, top) for x in np.arange(-54.0, 30.0, 2.0)]
                + [(30.0, y) for y in np.arange(top, -22.0, -2.0)])
        return GlobalPlanner([TrajectoryRouter(*trail(loop)), MapRouter(network)]).plan((-54.0, -19.0), (30.0, -21.0))

    near = detour(-12.0)
    assert near.source == "trajectory" and near.length_m < 1.25 * 85.0 + 10.0
    # half again as long: the map's walk (a medium task's 147 m trail for a 91 m walk, SPL 0.64)
    far = detour(3.0)
    assert far.source == "road_network" and far.length_m < 90.0


def test_a_route_twenty_times_the_straight_line_is_suspect():
    from services.planner.global_route import suspect_route

    assert suspect_route(234_750.0, 91.0)  # the planner on Helsinki, the goal in another town
    assert not suspect_route(300.0, 91.0)  # round a block or two
    assert not suspect_route(150.0, 1.0)  # a goal next to the robot across a wall: the line counts as 10 m
    assert suspect_route(201.0, 1.0) and suspect_route(61.0, 2.0, ratio=3.0, floor_m=20.0)
