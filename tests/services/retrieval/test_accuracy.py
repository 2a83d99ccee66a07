"""Retrieval accuracy and recall@3 on a graph built from a simulator run: the robot drives the
test campus, the real perception core and the graph core map what it sees, and queries in
words (building names in two languages, objects by paraphrase, by the building they are by,
and the nearest one to the robot) are judged against the simulator's world (within 10 m, the
paper's success radius)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from services.graph.config import GraphCoreConfig
from services.graph.core import EmbodiedGraph, buildings_from_world
from services.retrieval.core import GraphView, Retriever
from shared.embedding import default_embedder
from shared.llm import EmbeddedModel
from shared.world import load_world
from shared.world.labels import CATEGORIES
from tests.campus import CAMPUS, write_campus
from tests.services.graph.test_healing import drive, matched


@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    world = load_world(write_campus(tmp_path_factory.mktemp("campus")), seed=0, synthetic_density=30.0,
                       origin=(CAMPUS.lat0, CAMPUS.lon0))
    graph = EmbodiedGraph(GraphCoreConfig(), default_embedder(), world.frame, buildings_from_world(world))
    drive(world, graph, seed=1)
    return world, graph, GraphView(graph.nodes, graph.edges), matched(graph, world)


def queries(world, view: GraphView, seen: dict[str, str]):
    """(text, judge, location) triples from what the robot saw."""
    rng = np.random.default_rng(3)
    out = []
    for name, building in (("Library", "Library"), ("Main Hall", "Main Hall"), ("Päätalo", "Main Hall"), ("the labs", "Labs")):
        footprint = next(b.footprint for b in world.buildings if b.name == building)
        out.append((name, lambda h, f=footprint: shapely.Point(h.x, h.y).distance(f) <= 10.0, None))
    objects = {o.id: o for o in world.objects}
    named = [b for b in world.buildings if b.name]
    for object_id in sorted(seen):
        obj = objects[object_id]
        category = CATEGORIES[obj.category]
        names = {n.casefold() for n in category.names}
        said = category.names[int(rng.integers(len(category.names)))]

        def judge(hit, o=obj, names=names):
            node = view.nodes[hit.node_id]
            labels = {str(v).casefold() for v in node.attributes.get("labels") or [node.label]}
            return hit.kind == "object" and bool(labels & names) and math.hypot(hit.x - o.position[0], hit.y - o.position[1]) <= 10.0

        out.append((f"a {said}", judge, (obj.position[0] + 4.0, obj.position[1] - 3.0)))  # the nearest one
        point = shapely.Point(obj.position[0], obj.position[1])
        near = min(named, key=lambda b: b.footprint.distance(point))
        if near.footprint.distance(point) <= 30.0:
            out.append((f"the {said} by the {near.name}", judge, None))
    return out


async def test_accuracy_and_recall_at_3_on_a_mapped_campus(mapped):
    world, graph, view, seen = mapped
    assert len(seen) >= 8
    model, retriever = EmbeddedModel(), Retriever()
    top1, top3 = [], []
    for text, judge, location in queries(world, view, seen):
        answer = await retriever.query(view, text, model, k=3, location=location)
        ok = [judge(h) for h in answer.hits]
        top1.append(bool(ok and ok[0]))
        top3.append(any(ok))
        assert answer.calls <= len(answer.levels) + 1
    accuracy, recall = float(np.mean(top1)), float(np.mean(top3))
    print(f"{len(top1)} queries: accuracy {accuracy:.3f}, recall@3 {recall:.3f}")
    assert accuracy >= 0.65 and recall >= 0.8, (accuracy, recall)  # measured: 0.733 and 0.900 of 30
