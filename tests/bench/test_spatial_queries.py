"""The Helsinki spatial query set: every kind is there, and each answer is what the map's
geometry makes it (unique where the generator says so)."""

from __future__ import annotations

import math

import pytest

from bench.spatial_queries import spatial_queries
from shared.world import load_world
from shared.world.knowledge import load_knowledge


@pytest.fixture(scope="module")
def helsinki():
    world = load_world(None, seed=0, synthetic_density=0.5)
    return world, load_knowledge(None, world.frame)


def test_the_query_set_has_every_kind_with_answers_on_the_map(helsinki):
    world, knowledge = helsinki
    queries = spatial_queries(world, knowledge, list(world.objects), seed=0, per_kind=5)
    kinds = {q.kind for q in queries}
    assert kinds == {"corner", "on_street", "across", "near_fi", "place_en", "place_fi", "transit"}
    assert all(q.targets for q in queries)
    corners = {c.label: c for c in knowledge.intersections}
    for q in queries:
        if q.kind == "corner":
            a_b = q.text.split(" at the corner of ", 1)[1].replace(" and ", " & ", 1)
            assert math.dist(corners[a_b].xy, q.targets[0]) <= 20.0, q.text
        if q.kind == "transit":
            assert q.location is not None and q.text.startswith("the stop for the ")
    # the same seed, the same set
    again = spatial_queries(world, knowledge, list(world.objects), seed=0, per_kind=5)
    assert [q.text for q in again] == [q.text for q in queries]
