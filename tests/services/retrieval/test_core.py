"""Hierarchical retrieval on a graph the graph core built on the test campus: buildings by
name (in any of their languages), objects by paraphrase and by the building they are by, the
robot's position breaking ties, one model call per level, and the flat baseline."""

from __future__ import annotations

import pytest

from services.graph.config import GraphCoreConfig
from services.graph.core import EmbodiedGraph, buildings_from_world
from services.retrieval.core import GraphView, RetrievalConfig, Retriever
from shared.embedding import default_embedder
from shared.llm import EmbeddedModel
from shared.messages import (
    Box3D,
    EgoState,
    NodeKind,
    ObjectObservation,
    ObjectObservations,
    Pose,
    Vec3,
)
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


def best(answer):
    return answer.hits[0]


@pytest.fixture(scope="module")
def model() -> EmbeddedModel:
    return EmbeddedModel()


async def ask(view, model, text, config: RetrievalConfig | None = None, **kw):
    return await Retriever(config or RetrievalConfig()).query(view, text, model, **kw)


async def test_a_building_by_its_name_and_by_what_it_is(view, model):
    assert best(await ask(view, model, "the library")).label == "Library"
    assert best(await ask(view, model, "Main Hall")).label == "Main Hall"
    assert best(await ask(view, model, "Päätalo")).label == "Main Hall"  # its Finnish name


async def test_an_object_by_a_paraphrase(view, model):
    hit = best(await ask(view, model, "the mailbox"))
    assert hit.kind == "object" and hit.label == "post box"
    assert hit.lat is not None and hit.path[-1] == hit.node_id and len(hit.path) >= 2


async def test_an_object_by_the_building_it_is_by(view, model):
    hit = best(await ask(view, model, "the bench by the main hall"))
    assert hit.label == "bench" and hit.x < -20
    hit = best(await ask(view, model, "the bench near the library"))
    assert hit.label == "bench" and hit.x > 0


async def test_nearness_to_the_robot_ranks_alike_candidates(view, model):
    campus = RetrievalConfig(theta_m=20.0)  # the test campus is small: nearness on its scale
    near_hall = best(await ask(view, model, "a bench", campus, location=(-30.0, -15.0)))
    near_library = best(await ask(view, model, "a bench", campus, location=(8.0, -5.0)))
    assert near_hall.x < -20 < 0 < near_library.x


async def test_one_model_call_per_level_and_an_explanation(view, model):
    answer = await ask(view, model, "the mailbox")
    assert answer.calls == len(answer.levels) and answer.calls <= 6 and not answer.degraded
    assert answer.levels[0].candidates == len(view.roots) and answer.levels[0].opened
    assert all(level.top for level in answer.levels)
    assert answer.backend == "embedded-extractive" and answer.latency_ms > 0


async def test_flat_retrieval_finds_the_same_in_one_call_over_everything(view, model):
    retriever = Retriever()
    flat = await retriever.flat(view, "the mailbox", model)
    assert flat.calls == 1 and best(flat).label == "post box"
    assert flat.levels == [] and flat.mode == "flat"


def test_the_view_knows_roots_children_and_words(view):
    kinds = {view.nodes[r].kind for r in view.roots}
    assert NodeKind.BUILDING in kinds and all(view.nodes[r].kind != NodeKind.EGO for r in view.roots)
    post_box = next(n for n in view.nodes.values() if n.label == "post box")
    assert view.text(post_box.id).startswith("post box") and "by Library" in view.text(post_box.id)
