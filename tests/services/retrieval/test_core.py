"""Hierarchical retrieval on a graph the graph core built on the test campus: buildings by
name (in any of their languages), objects by paraphrase and by the building they are by, the
robot's position breaking ties, one model call per level, and the flat baseline."""

from __future__ import annotations

import pytest

from services.retrieval.core import RetrievalConfig, Retriever, Speller
from shared.llm import EmbeddedModel
from shared.messages import (
    NodeKind,
)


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


@pytest.mark.parametrize(("text", "robot"), [("the fire hydrant", (-30.0, -13.0)), ("the traffic cone", (-30.0, -13.0)),
                                           ("the bike rack", (10.0, -3.0)), ("a hydrant", (10.0, -3.0))])
async def test_nearness_never_turns_the_answer_into_another_kind_of_thing(view, model, text, robot):
    """The embedding's relevance is flat (a bicycle rack 0.62 for "fire hydrant", the hydrant
    0.98): mixed in as it is, nearness sends the robot to the rack beside it. Relative to the
    best hit and squared (the default), the kind asked for wins wherever it stands. (The words
    of a label, "bicycle rack", would win either way: paraphrases show the embedding alone.)"""
    campus = RetrievalConfig(theta_m=20.0)
    wanted = text.split()[-1]
    assert wanted in best(await ask(view, model, text, campus, location=robot)).label
    unsharpened = campus.model_copy(update={"relevance_power": 1.0})
    assert wanted not in best(await ask(view, model, text, unsharpened, location=robot)).label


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


async def test_a_name_the_detector_gave_once_does_not_outrank_a_thing_seen_for_minutes(tmp_path, model):
    """A false detection: a "potted plant" box once on a street sign's points, beside the
    robot; the plant pot 60 m off was seen 125 times under four names ("potted plant" in 29)."""
    from services.retrieval.core import GraphView
    from shared.messages import GraphNode, Vec3
    from tests.town import town_graph

    nodes, edges = town_graph(tmp_path)
    nodes["object/once"] = GraphNode(id="object/once", kind=NodeKind.OBJECT, label="potted plant",
                                     position=Vec3(x=-10.0, y=-60.0), observations=1,
                                     attributes={"labels": ["potted plant"], "label_counts": [1]})
    nodes["object/pot"] = GraphNode(id="object/pot", kind=NodeKind.OBJECT, label="plant pot",
                                    position=Vec3(x=-10.0, y=-120.0), observations=125,
                                    attributes={"labels": ["plant pot", "flower pot", "potted plant", "planter"],
                                                "label_counts": [34, 33, 29, 29]})
    view = GraphView(nodes, edges)
    robot = (-10.0, -55.0)
    assert best(await ask(view, model, "find the potted plant", location=robot)).node_id == "object/pot"
    # every node as sure: the one-off name, exactly the words asked for and nearer, wins
    trusting = RetrievalConfig(evidence_observations=0.0)
    assert best(await ask(view, model, "find the potted plant", trusting, location=robot)).node_id == "object/once"


def test_a_query_asked_again_is_spelled_against_the_names_once_with_the_same_scores():
    names = ["kansalliskirjasto", "kansallisteatteri", "Ateneum", "Synsam Erottaja", "erottaja", ""]
    query = "kansalliskirjasto, the national library"
    fresh = [Speller(query)(n) for n in names]
    speller = Speller.of(query)
    assert Speller.of(query) is speller and Speller.of("another query") is not speller
    assert [speller(n) for n in names] == fresh == [speller(n) for n in names]
    assert fresh[0] > 0.9 > fresh[2] and fresh[-1] == 0.0
