"""The coverage exploration: over an area's walking network, blind to the tasks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError
from shapely.geometry import LineString, box

from services.sim.__main__ import plan_exploration
from services.sim.config import SimOptions
from services.sim.episodes import EpisodeRunner, place_tasks
from services.sim.exploration import ExploreArea, area_polygon, coverage_route, seen_by
from services.sim.tasks import parse_tasks
from shared.config import ConfigError
from shared.world.model import WalkNetwork
from tests.campus import CAMPUS, campus_file  # noqa: F401
from tests.services.sim.test_episodes import sim, task  # noqa: F401


def grid(n: int = 6, spacing: float = 20.0) -> WalkNetwork:
    """An n x n street grid, `spacing` apart: rows and columns of footways."""
    lines = []
    for i in range(n):
        row = np.array([[j * spacing, i * spacing] for j in range(n)])
        col = np.array([[i * spacing, j * spacing] for j in range(n)])
        lines.append(([f"{j},{i}" for j in range(n)], row, {"kind": "footway"}))
        lines.append(([f"{i},{j}" for j in range(n)], col, {"kind": "footway"}))
    return WalkNetwork.from_polylines(lines)


def max_gap_m(walk: WalkNetwork, area, route: np.ndarray, step_m: float = 1.0) -> float:
    """The farthest any point of the area's edges is from the route, measured apart from the
    route's own bookkeeping (shapely distances to the route as one line)."""
    line = LineString(route)
    worst = 0.0
    for _, _, d in walk.edges():
        piece = d["geometry"].intersection(area)
        for part in getattr(piece, "geoms", [piece]):
            if part.is_empty or part.length == 0:
                continue
            for s in np.arange(0.0, part.length + 1e-9, step_m):
                worst = max(worst, line.distance(part.interpolate(s)))
    return worst


def test_every_edge_of_the_area_comes_within_reach_and_no_edge_is_driven_twice_over():
    walk = grid()
    area = box(-1, -1, 101, 101)
    route = coverage_route(walk, area, cover_m=3.0)
    assert route.seen_fraction == pytest.approx(1.0) and not route.capped
    # checked apart from the route's own samples: every metre of every edge, at most 3 m off
    # (a sample every 4 m stands for 2 m either side: a metre's slack)
    assert max_gap_m(walk, area, route.points) <= 3.0 + 2.0
    assert seen_by(route.points, walk, area, cover_m=3.0) == pytest.approx(1.0)
    # a 3 m reach on streets 20 m apart: most edges must be driven, but not all of them twice
    assert route.edges_m == pytest.approx(walk.total_length_m, rel=0.01)
    assert 0.9 * route.edges_m < route.length_m < 1.6 * route.edges_m
    # a reach wider than the streets' spacing sees the grid from fewer streets
    wide = coverage_route(walk, area, cover_m=12.0)
    assert wide.seen_fraction == pytest.approx(1.0) and wide.length_m < 0.8 * route.length_m
    assert wide.summary()["route_over_edges"] == pytest.approx(wide.length_m / wide.edges_m, abs=1e-3)


def test_the_route_is_the_same_every_time_and_starts_at_the_node_nearest_the_centre():
    walk = grid()
    area = box(-1, -1, 101, 101)
    a, b = coverage_route(walk, area, cover_m=5.0), coverage_route(grid(), area, cover_m=5.0)
    assert a.points.tobytes() == b.points.tobytes()
    assert math.dist(a.points[0], (40.0, 40.0)) < 1e-9 or math.dist(a.points[0], (60.0, 60.0)) < 1e-9 \
        or math.dist(a.points[0], (40.0, 60.0)) < 1e-9 or math.dist(a.points[0], (60.0, 40.0)) < 1e-9
    assert (np.hypot(*np.diff(a.points, axis=0).T) > 0).all()  # no repeated vertices


def test_a_capped_route_stops_at_its_length_and_says_how_much_it_saw():
    walk = grid(n=10)
    area = box(-1, -1, 181, 181)
    full = coverage_route(walk, area, cover_m=3.0)
    cut = coverage_route(walk, area, cover_m=3.0, max_m=300.0)
    assert cut.capped and cut.length_m == pytest.approx(300.0, abs=1e-6)
    assert float(np.hypot(*np.diff(cut.points, axis=0).T).sum()) == pytest.approx(300.0, abs=1e-6)
    assert 0.0 < cut.seen_fraction < full.seen_fraction == pytest.approx(1.0)
    assert cut.summary()["capped"] is True and full.summary()["capped"] is False


def test_only_the_area_is_covered_and_a_route_may_pass_outside_it_to_get_there():
    walk = grid(n=10)
    area = box(119, 119, 181, 181)  # the far corner of the grid
    route = coverage_route(walk, area, cover_m=3.0)
    assert route.seen_fraction == pytest.approx(1.0)
    assert route.edges_m == pytest.approx(4 * 3 * 20.0 * 2 + 2 * 4 * 1.0, abs=9.0)  # the 4x4 nodes' edges, cut at the box
    # nothing far from the area is covered for its own sake: the route stays near it
    assert np.all(route.points.min(axis=0) >= 100.0)


def test_an_area_is_a_circle_a_polygon_or_the_whole_map():
    to_enu = lambda lat, lon: CAMPUS.to_enu(lat, lon, 0.0)  # noqa: E731
    circle = area_polygon(ExploreArea(radius_m=50.0), to_enu)
    assert circle.area == pytest.approx(math.pi * 50.0**2, rel=0.01) and abs(circle.centroid.x) < 1e-6
    lat, lon, _ = CAMPUS.to_wgs84(100.0, 0.0, 0.0)
    moved = area_polygon(ExploreArea(radius_m=10.0, centre=(float(lat), float(lon))), to_enu)
    assert moved.centroid.x == pytest.approx(100.0, abs=0.01)
    ring = [tuple(float(v) for v in CAMPUS.to_wgs84(x, y, 0.0)[:2]) for x, y in ((0, 0), (20, 0), (20, 10), (0, 10))]
    assert area_polygon(ExploreArea(polygon=ring), to_enu).area == pytest.approx(200.0, rel=0.01)
    assert area_polygon(ExploreArea(), to_enu, bounds=(0, 0, 5, 4)).area == pytest.approx(20.0)
    with pytest.raises(ValueError):
        area_polygon(ExploreArea(), to_enu)  # the whole map needs its bounds
    for bad in ({"radius_m": 5.0, "polygon": ring}, {"centre": (60.2, 24.9)}, {"radius_m": -1.0},
                {"radius_m": 5.0, "centre": (91.0, 0.0)}, {"polygon": ring[:2]}, {"radius_m": math.nan},
                {"radius": 5.0}):
        with pytest.raises(ValidationError):
            ExploreArea.model_validate(bad)


def _runner(sim, targets):  # noqa: F811
    tasks = [task(sim, (-60.0, -20.0), xy, id=f"t{i}") for i, xy in enumerate(targets)]
    return EpisodeRunner(sim, place_tasks(parse_tasks(tasks), sim))


def test_the_simulator_s_route_for_one_area_is_byte_identical_whatever_the_tasks(sim):  # noqa: F811
    options = SimOptions(explore="only", explore_area=ExploreArea(radius_m=60.0), explore_cover_m=8.0)
    routes = [plan_exploration(options, sim, runner) for runner in
              (_runner(sim, [(40.0, 30.0)]), _runner(sim, [(-10.0, -20.0), (40.0, -50.0)]), None)]
    assert routes[0].tobytes() == routes[1].tobytes() == routes[2].tobytes()
    # the old route follows the tasks, and needs them
    past = SimOptions(explore="only", explore_route="past_targets")
    assert plan_exploration(past, sim, _runner(sim, [(40.0, 30.0)])).tobytes() != \
        plan_exploration(past, sim, _runner(sim, [(40.0, -50.0)])).tobytes()
    with pytest.raises(ConfigError, match="needs a task file"):
        plan_exploration(past, sim, None)


def test_an_area_with_no_walkable_edge_is_a_configuration_error(sim):  # noqa: F811
    lat, lon, _ = CAMPUS.to_wgs84(0.0, -500.0, 0.0)
    options = SimOptions(explore="only", explore_area=ExploreArea(radius_m=20.0, centre=(float(lat), float(lon))))
    with pytest.raises(ConfigError, match="holds no walkable edge"):
        plan_exploration(options, sim, None)


def test_the_area_comes_from_the_environment_as_json(monkeypatch):
    from services.sim.config import SimSettings

    monkeypatch.setenv("CAUSALNAV_SIM__EXPLORE_AREA", '{"radius_m": 80, "centre": [60.2, 24.9]}')
    monkeypatch.setenv("CAUSALNAV_SIM__EXPLORE_KM", "2.5")
    settings = SimSettings()
    assert settings.sim.explore_area == ExploreArea(radius_m=80.0, centre=(60.2, 24.9))
    assert settings.sim.explore_km == 2.5 and settings.sim.explore_route == "coverage"
    assert settings.sim.explore_cover_m == 12.0
