"""The test driver: routes of the asked length along the walk network, followed closely."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from services.sim.agents import CrowdConfig
from services.sim.autopilot import follow, long_route, route_length, start_state, truncate
from services.sim.core import Simulation, SimulationConfig
from shared.world import load_world
from tests.campus import CAMPUS


def test_truncate_cuts_a_polyline_at_a_length():
    route = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    cut = truncate(route, 15.0)
    assert cut.tolist() == [[0.0, 0.0], [10.0, 0.0], [10.0, 5.0]]
    assert truncate(route, 50.0) is route


def test_the_robot_follows_a_route_of_the_asked_length_to_its_end(campus_file):
    world = load_world(campus_file, seed=0, synthetic_density=0.0, origin=(CAMPUS.lat0, CAMPUS.lon0))
    walk = world.walk_network.largest_component()
    route = long_route(walk, (-60.0, -20.0), 90.0, np.random.default_rng(1))
    assert route_length(route) == pytest.approx(90.0, abs=1e-6)
    sim = Simulation(world, SimulationConfig(crowd=CrowdConfig(pedestrians=0, vehicles=0, quasi_static=0)),
                     seed=0, start=start_state(route))
    line = shapely.LineString(route)
    deviation = [line.distance(shapely.Point(sim.state.x, sim.state.y)) for _ in follow(sim, route, speed=1.3)]
    end = np.hypot(sim.state.x - route[-1, 0], sim.state.y - route[-1, 1])
    assert end <= 1.5, end
    assert np.percentile(deviation, 95) < 1.0, max(deviation)
    assert sim.path.length_m == pytest.approx(90.0, rel=0.1)


def test_an_out_and_back_stub_is_driven_to_its_tip(campus_file):
    # along the campus walk and back (the exploration's detour to a target): the two legs lie
    # on each other, and a follower that looks for the nearest route point turns back early
    world = load_world(campus_file, seed=0, synthetic_density=0.0, origin=(CAMPUS.lat0, CAMPUS.lon0))
    route = np.array([[-60.0, -20.0], [-30.0, -20.0], [-60.0, -20.0]])
    sim = Simulation(world, SimulationConfig(crowd=CrowdConfig(pedestrians=0, vehicles=0, quasi_static=0)),
                     seed=0, start=start_state(route))
    farthest = max(sim.state.x for _ in follow(sim, route, speed=1.3))
    assert farthest >= -30.0 - 0.8, farthest
    assert np.hypot(sim.state.x + 60.0, sim.state.y + 20.0) <= 1.5  # and back
