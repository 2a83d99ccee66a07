"""A graph built yesterday heals today: the robot drives the campus walk on day 0, things are
taken away overnight, and on day 1 the same drive removes their nodes (the temporal window)
while every object still standing keeps its node. Real simulator sensors, the real perception
core, the graph core (no bus)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from services.graph.config import GraphCoreConfig
from services.graph.core import EmbodiedGraph, buildings_from_world
from services.perception.config import PerceptionOptions
from services.perception.pipeline import Perception
from services.sim.agents import CrowdConfig
from services.sim.core import Simulation, SimulationConfig
from services.sim.robot import RobotState
from shared.embedding import default_embedder
from shared.messages import NodeKind
from shared.world import load_world
from tests.campus import CAMPUS, write_campus

TICKS = 300  # 30 s at 1.5 m/s: 45 m along the walk


def drive(world, graph: EmbodiedGraph, seed: int) -> None:
    sim = Simulation(world, SimulationConfig(crowd=CrowdConfig(pedestrians=4, vehicles=0, quasi_static=0)),
                     seed=seed, start=RobotState(-45.0, -20.0, 0.0, 0.0, 0.0))
    perception = Perception(PerceptionOptions(odometry_runner="inline", lidar_odometry=False), world.frame,
                            sim.config.lidar.T_base_lidar)
    perception.on_camera_info(sim.camera.info())
    graph.on_camera_info(sim.camera.info(), sim.config.lidar.T_base_lidar)
    for n in range(TICKS):
        m = sim.step(1.5, 0.0).messages
        produced = perception.on_gnss(m["gnss"]) + perception.on_imu(m["imu"]) + perception.on_odometry(m["wheel_odometry"])
        produced += perception.on_cloud(m["lidar"])
        if "camera_detections" in m:
            produced += perception.on_detections(m["camera_detections"])
        for message in produced:
            graph.on_message(message)
        if n % 10 == 9:
            graph.cycle(message.stamp)
    perception.close()


def matched(graph: EmbodiedGraph, world) -> dict[str, str]:
    """World object id → the graph's object node within 1.5 m of it."""
    out = {}
    nodes = [n for n in graph.nodes.values() if n.kind == NodeKind.OBJECT]
    for obj in world.objects:
        near = [n for n in nodes if math.hypot(n.position.x - obj.position[0], n.position.y - obj.position[1]) < 1.5]
        if near:
            out[obj.id] = min(near, key=lambda n: math.hypot(n.position.x - obj.position[0], n.position.y - obj.position[1])).id
    return out


@pytest.fixture(scope="module")
def two_days(tmp_path_factory):
    world = load_world(write_campus(tmp_path_factory.mktemp("campus")), seed=0, synthetic_density=30.0,
                       origin=(CAMPUS.lat0, CAMPUS.lon0))
    buildings = buildings_from_world(world)
    graph = EmbodiedGraph(GraphCoreConfig(), default_embedder(), world.frame, buildings)
    drive(world, graph, seed=1)
    day0 = matched(graph, world)
    # overnight: half of what the robot mapped is taken away; the graph restarts from its store
    taken = sorted(day0)[::2]
    day1_world = dataclasses.replace(world, objects=tuple(o for o in world.objects if o.id not in taken))
    graph = EmbodiedGraph.restore(graph.snapshot(), graph.config, default_embedder(), world.frame, buildings)
    drive(day1_world, graph, seed=2)
    return world, day0, taken, graph


def test_day_zero_maps_the_objects_along_the_walk(two_days):
    _, day0, _, _ = two_days
    assert len(day0) >= 6


def test_day_one_removes_what_was_taken_away_and_keeps_the_rest(two_days):
    world, day0, taken, graph = two_days
    nodes = set(graph.nodes)
    gone = [obj for obj in taken if day0[obj] not in nodes]
    kept = [obj for obj in day0 if obj not in taken and day0[obj] in nodes]
    # the window removed them (a mover's corridor may have taken one first)
    assert graph.counts["objects_unseen"] >= 1
    assert graph.counts["objects_unseen"] + graph.counts["objects_dynamic"] >= len(gone)
    assert len(gone) >= 2 / 3 * len(taken), f"only {len(gone)} of {len(taken)} removed objects left the graph"
    assert len(kept) >= 0.9 * (len(day0) - len(taken)), "objects still standing were removed"
