"""Eq. 5: paraphrases at one spot are one node; different things, or the same thing far apart,
are two."""

from __future__ import annotations

import pytest

from services.graph.association import AssociationConfig, ObjectAssociator
from shared.embedding import default_embedder
from shared.messages import Box3D, ObjectObservation, Vec3


def obs(label: str, x: float, y: float, track: int = 1, labels: list[str] | None = None) -> ObjectObservation:
    return ObjectObservation(track_id=track, label=label, labels=labels or [label], score=0.9,
                             box=Box3D(center=Vec3(x=x, y=y, z=0.5), size=Vec3(x=0.6, y=0.6, z=1.0)),
                             position=Vec3(x=x, y=y, z=0.5))


@pytest.fixture
def associator():
    return ObjectAssociator(default_embedder(), AssociationConfig())


def test_paraphrases_at_one_spot_merge_into_one_node(associator):
    a, created_a = associator.observe(obs("trash can", 10.0, 2.0, track=1), 0.0)
    b, created_b = associator.observe(obs("garbage bin", 10.3, 2.1, track=7), 5.0)  # another track, later
    c, _ = associator.observe(obs("waste basket", 9.8, 1.9, track=9), 9.0)
    assert created_a and not created_b and a is b is c
    assert set(a.labels) == {"trash can", "garbage bin", "waste basket"} and a.observations == 3
    assert a.position[0] == pytest.approx((10.0 + 10.3 + 9.8) / 3)
    assert a.first_seen == 0.0 and a.last_seen == 9.0


def test_distinct_things_side_by_side_stay_apart(associator):
    bench, _ = associator.observe(obs("bench", 0.0, 0.0, track=1), 0.0)
    bike, created = associator.observe(obs("bicycle", 0.6, 0.2, track=2), 0.0)
    assert created and bike is not bench
    hydrant, created = associator.observe(obs("fire hydrant", 0.3, -0.4, track=3), 0.0)
    assert created and len(associator.nodes) == 3


def test_the_same_kind_of_thing_far_apart_is_two_nodes(associator):
    first, _ = associator.observe(obs("trash can", 0.0, 0.0), 0.0)
    second, created = associator.observe(obs("trash can", 5.0, 0.0), 1.0)
    assert created and first is not second
    assert [n.id for n in associator.near(5.2, 0.1)] == [second.id]


def test_a_removed_node_is_gone_from_the_neighbourhood_and_its_track(associator):
    node, _ = associator.observe(obs("bench", 3.0, 3.0, track=4), 0.0)
    associator.remove(node.id)
    assert associator.near(3.0, 3.0) == []
    again, created = associator.observe(obs("bench", 3.0, 3.0, track=4), 1.0)
    assert created and again.id != node.id
