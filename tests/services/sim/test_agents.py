import math

import networkx as nx
import numpy as np
import pytest

from services.sim.agents import AgentKind, Crowd, CrowdConfig


def grid(n: int = 8, spacing: float = 10.0) -> tuple[nx.Graph, callable]:
    graph = nx.grid_2d_graph(n, n)
    return graph, lambda node: (node[0] * spacing, node[1] * spacing)


def crowd(seed: int = 0, **overrides) -> Crowd:
    walk, xy = grid()
    road, _ = grid()
    config = CrowdConfig(**{"pedestrians": 20, "vehicles": 5, "quasi_static": 5, **overrides})
    return Crowd(walk, road, xy, config, np.random.default_rng(seed))


def run(c: Crowd, seconds: float, dt: float = 0.1) -> list[list[tuple[float, float, float, float]]]:
    frames = []
    for _ in range(int(seconds / dt)):
        c.step(dt)
        frames.append([(a.x, a.y, a.vx, a.vy) for a in c.agents])
    return frames


def test_same_seed_same_motion_and_other_seed_differs():
    assert run(crowd(3), 20) == run(crowd(3), 20)
    assert run(crowd(3), 20) != run(crowd(4), 20)


def test_pedestrians_walk_near_the_paths_at_their_own_speeds_and_pause():
    c = crowd(1, pedestrian_pause_probability=0.3, vehicles=0, quasi_static=0)
    speeds = {a.id: a.speed for a in c.agents}
    assert len(set(speeds.values())) > 10 and all(0.5 <= s <= 2.2 for s in speeds.values())
    paused = moving = 0
    for _ in range(600):
        c.step(0.1)
        for a in c.agents:
            # within the lateral offset (+ a corner cut) of a grid line
            off = min(abs(a.x - round(a.x / 10) * 10), abs(a.y - round(a.y / 10) * 10))
            assert off <= c.config.lateral_offset_m * math.sqrt(2) + 1e-6
            speed = math.hypot(a.vx, a.vy)
            assert speed <= a.speed + 1e-6
            paused += speed == 0.0
            moving += speed > 0.0
    assert paused > 0 and moving > paused


def test_vehicles_stop_at_intersections_and_drive_between_them():
    c = crowd(2, pedestrians=0, quasi_static=0, vehicles=6)
    stopped_at_junction = driving = 0
    for _ in range(1000):
        c.step(0.1)
        for a in c.agents:
            assert a.kind is AgentKind.VEHICLE
            if a.moving:
                driving += 1
            elif a.wait_s > 0:
                degree = c._road.degree(a.node)
                assert degree >= 3
                stopped_at_junction += 1
    assert driving > 0 and stopped_at_junction > 0


def test_vehicles_pull_away_and_brake_for_the_junctions_they_stop_at():
    c = crowd(2, pedestrians=0, quasi_static=0, vehicles=6, vehicle_speed=(8.0, 0.5))
    accel, brake, dt = c.config.vehicle_accel_mps2, c.config.vehicle_brake_mps2, 0.1
    last = {a.id: 0.0 for a in c.agents}
    pulled_away = braked = 0
    for _ in range(1500):
        c.step(dt)
        for a in c.agents:
            speed = math.hypot(a.vx, a.vy)
            # never faster than its own speed, never more than the acceleration's gain a tick
            assert speed <= a.speed + 1e-6 and speed <= last[a.id] + accel * dt + 1e-6
            if a.wait_s > 0 and speed > 0:  # it has just stopped at a junction: it came in slowly
                assert speed <= max(2 * brake * dt, 0.5) + 1e-6
                braked += 1
            if last[a.id] == 0 and speed > 0:
                assert speed <= accel * dt + 1e-6  # from standing: one tick's gain
                pulled_away += 1
            last[a.id] = speed
    assert pulled_away > 5 and braked > 5
    # at full speed between junctions 80 m apart (8 m/s needs 26 s to reach across 10 m blocks: never)
    assert max(math.hypot(a.vx, a.vy) for a in c.agents) < 8.0


def test_quasi_static_objects_stay_then_move_then_settle():
    c = crowd(5, pedestrians=0, vehicles=0, quasi_static=6, quasi_static_dwell_s=(5.0, 10.0))
    start = {a.id: (a.x, a.y) for a in c.agents}
    assert all(not a.moving for a in c.agents)
    run(c, 4.0)
    assert {a.id: (a.x, a.y) for a in c.agents} == start  # still parked
    moved = set()
    for _ in range(600):
        c.step(0.1)
        moved |= {a.id for a in c.agents if a.moving}
    assert len(moved) >= 4
    assert any(not a.moving for a in c.agents)


def test_an_empty_network_is_an_error():
    with pytest.raises(ValueError):
        Crowd(nx.Graph(), None, lambda n: (0, 0), CrowdConfig(), np.random.default_rng(0))


def test_routes_are_networkx_shortest_paths_by_edge_length():
    """The crowd's router (scipy's Dijkstra on a sparse matrix) walks the paths networkx would,
    by each edge's `length_m` where it has one, and finds none between two islands."""
    from services.sim.agents import _Routes

    graph, xy = grid(6)
    rng = np.random.default_rng(3)
    for a, b in graph.edges:
        graph.edges[a, b]["length_m"] = float(rng.uniform(5.0, 15.0))
    graph.add_edge((10, 10), (11, 10), length_m=4.0)  # an island
    nodes = list(graph.nodes)
    routes = _Routes(graph, nodes, lambda a, b, d: d["length_m"])
    for _ in range(20):
        start, goal = (nodes[i] for i in rng.integers(36, size=2))
        want = nx.shortest_path(graph, start, goal, weight="length_m")
        assert routes.path(start, goal) == want
    assert routes.path((0, 0), (10, 10)) is None
    assert routes.path((10, 10), (11, 10)) == [(10, 10), (11, 10)]
