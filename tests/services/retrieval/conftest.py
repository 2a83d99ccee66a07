"""A graph the graph core built on the test campus, for the retrieval tests."""

from __future__ import annotations

import pytest

from services.graph.config import GraphCoreConfig
from services.graph.core import EmbodiedGraph, buildings_from_world
from services.retrieval.core import GraphView
from shared.embedding import default_embedder
from shared.messages import Box3D, EgoState, ObjectObservation, ObjectObservations, Pose, Vec3
from shared.world import load_world
from tests.campus import CAMPUS, write_campus

# (label, x, y): the Library spans (0, 0)-(30, 15), the Main Hall (-50, -10)-(-20, 20), the
# Labs two blocks around (60, -28)
THINGS = [
    ("post box", 15.0, -3.0), ("trash can", 5.0, -3.0), ("bench", 8.0, -3.5),
    ("bench", -35.0, -13.0), ("bicycle rack", -30.0, -13.0), ("bench", -26.0, -13.5),
    ("fire hydrant", 47.0, -35.0), ("traffic cone", 45.0, -20.0),
]


@pytest.fixture(scope="module")
def view(tmp_path_factory) -> GraphView:
    world = load_world(write_campus(tmp_path_factory.mktemp("campus")), seed=0, synthetic_density=0,
                       origin=(CAMPUS.lat0, CAMPUS.lon0))
    config = GraphCoreConfig(temporal_window=False, max_range_m=200.0)  # one standpoint sees the whole campus
    graph = EmbodiedGraph(config, default_embedder(), world.frame, buildings_from_world(world))
    for n in range(30):
        t = n * 0.1
        graph.on_ego(EgoState(stamp=t, pose=Pose(x=0.0, y=-20.0)))
        graph.on_objects(ObjectObservations(stamp=t, observations=[
            ObjectObservation(track_id=i, label=label, labels=[label], score=0.9, points=20, position=Vec3(x=x, y=y, z=0.5),
                              box=Box3D(center=Vec3(x=x, y=y, z=0.5), size=Vec3(x=0.6, y=0.6, z=1.0)))
            for i, (label, x, y) in enumerate(THINGS)]))
    graph.cycle(3.0)
    return GraphView(graph.nodes, graph.edges)


