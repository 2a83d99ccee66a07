"""Streets, corners and places of the map in the graph: their nodes and links, objects linked
to the street they stand on, perception confirming a place instead of duplicating it, and a
restore that keeps what perception made of the places."""

from __future__ import annotations

import math

import pytest

from services.graph.config import GraphCoreConfig
from services.graph.core import EmbodiedGraph, buildings_from_world
from services.graph.map_layer import AT_CORNER, BUILDING_PLACE, ON_STREET, STREET_CORNER
from shared.embedding import default_embedder
from shared.messages import EgoState, NodeKind, ObjectObservations, Pose, Vec3
from shared.world import load_world
from shared.world.knowledge import load_knowledge
from tests.services.graph.test_core import obs
from tests.town import TOWN, write_town


@pytest.fixture
def town_map(tmp_path):
    path = write_town(tmp_path)
    world = load_world(path, origin=TOWN, synthetic_density=0)
    return buildings_from_world(world), load_knowledge(path, TOWN)


def make(town_map, **config) -> EmbodiedGraph:
    buildings, knowledge = town_map
    return EmbodiedGraph(GraphCoreConfig(temporal_window=False, **config), default_embedder(), TOWN, buildings, knowledge)


def edges_of(graph: EmbodiedGraph, kind: str) -> set[tuple[str, str]]:
    return {(s, t) for s, t, k in graph.edges if k == kind}


def building_id(graph: EmbodiedGraph, label: str) -> str:
    return next(n.id for n in graph.nodes.values() if n.kind == NodeKind.BUILDING and n.label == label)


def test_streets_corners_and_places_are_nodes_from_the_map_in_the_first_delta(town_map):
    graph = make(town_map)
    delta = graph.cycle(0.0)
    kinds = {n.id: n.kind for n in delta.upserted_nodes}
    assert kinds["street/main_street"] == NodeKind.STREET
    assert kinds["intersection/fifth_avenue+main_street"] == NodeKind.INTERSECTION
    assert kinds["place/node/100"] == NodeKind.PLACE
    main = graph.nodes["street/main_street"]
    assert main.attributes["source"] == "map" and "Pääkatu" in main.attributes["names"]
    assert main.lat is not None and abs(main.position.y) < 0.5
    stop = graph.nodes["place/node/200"]
    assert stop.attributes["routes"] == ["bus 4 to Harbour"] and stop.attributes["route_refs"] == ["4"]


def test_the_map_nodes_are_linked_to_each_other_and_to_the_buildings(town_map):
    graph = make(town_map)
    graph.cycle(0.0)
    hall = building_id(graph, "Town Hall")
    assert ("street/main_street", "intersection/fifth_avenue+main_street") in edges_of(graph, STREET_CORNER)
    assert ("street/fifth_avenue", "intersection/fifth_avenue+main_street") in edges_of(graph, STREET_CORNER)
    assert (hall, "street/main_street") in edges_of(graph, ON_STREET)
    assert (hall, "place/node/101") in edges_of(graph, BUILDING_PLACE)  # the cellar is inside the hall
    assert ("place/node/100", "intersection/fifth_avenue+main_street") in edges_of(graph, AT_CORNER)
    # the Harbour Office is 60 m up Harbour Road from Main Street: on the road, at no corner
    office = building_id(graph, "Harbour Office")
    assert (office, "street/harbour_road") in edges_of(graph, ON_STREET)
    assert not any(s == office for s, _ in edges_of(graph, AT_CORNER))


def test_an_object_is_linked_to_its_street_and_corner_and_relinked_when_it_moves(town_map):
    graph = make(town_map)
    graph.cycle(0.0)
    graph.on_ego(EgoState(stamp=1.0, pose=Pose(x=0.0, y=-5.0), velocity=Vec3()))
    graph.on_objects(ObjectObservations(stamp=1.0, observations=[obs("post box", 4.0, 4.0, 1)]))
    graph.cycle(1.0)
    (node_id,) = [n.id for n in graph.nodes.values() if n.kind == NodeKind.OBJECT]
    assert (node_id, "intersection/fifth_avenue+main_street") in edges_of(graph, AT_CORNER)
    assert {(node_id, "street/main_street"), (node_id, "street/fifth_avenue")} <= edges_of(graph, ON_STREET)


def test_seeing_a_place_of_the_map_confirms_and_refines_it_instead_of_adding_an_object(town_map):
    graph = make(town_map)
    graph.cycle(0.0)
    for n in range(5):
        t = 1.0 + n * 0.1
        graph.on_ego(EgoState(stamp=t, pose=Pose(x=100.0, y=-2.0), velocity=Vec3()))
        graph.on_objects(ObjectObservations(stamp=t, observations=[obs("bus stop", 101.0, 6.5, 1)]))
    graph.cycle(2.0)
    assert not [n for n in graph.nodes.values() if n.kind == NodeKind.OBJECT]
    stop = graph.nodes["place/node/200"]
    assert stop.observations == 5 and stop.last_seen == pytest.approx(1.4)
    # the map's position counts as one sighting: 5 of 6 at (101, 6.5)
    assert stop.position.x == pytest.approx((100.0 + 5 * 101.0) / 6, abs=1e-6)
    assert graph.counts["places_confirmed"] == 5
    # a bench at the stop is a bench: an object of its own
    graph.on_objects(ObjectObservations(stamp=2.5, observations=[obs("bench", 101.0, 7.0, 2)]))
    graph.on_ego(EgoState(stamp=2.5, pose=Pose(x=100.0, y=-2.0), velocity=Vec3()))
    graph.on_objects(ObjectObservations(stamp=2.5, observations=[obs("bench", 101.0, 7.0, 2)]))
    graph.cycle(3.0)
    assert [n.label for n in graph.nodes.values() if n.kind == NodeKind.OBJECT] == ["bench"]


def test_a_restored_graph_keeps_the_map_nodes_and_what_was_seen_of_them(town_map):
    graph = make(town_map)
    graph.cycle(0.0)
    graph.on_ego(EgoState(stamp=1.0, pose=Pose(x=100.0, y=-2.0), velocity=Vec3()))
    graph.on_objects(ObjectObservations(stamp=1.0, observations=[obs("bus stop", 101.0, 6.0, 1), obs("post box", 4.0, 4.0, 2)]))
    graph.on_ego(EgoState(stamp=1.05, pose=Pose(x=0.0, y=-5.0), velocity=Vec3()))
    graph.cycle(1.0)
    buildings, knowledge = town_map
    restored = EmbodiedGraph.restore(graph.snapshot(), graph.config, default_embedder(), TOWN, buildings, knowledge)
    assert restored.cycle(2.0) is None  # nothing changed: nothing to send
    assert restored.nodes["place/node/200"].observations == 1
    restored.on_ego(EgoState(stamp=3.0, pose=Pose(x=100.0, y=-2.0), velocity=Vec3()))
    restored.on_objects(ObjectObservations(stamp=3.0, observations=[obs("bus stop", 101.0, 6.0, 1)]))
    delta = restored.cycle(3.0)
    (stop,) = [n for n in delta.upserted_nodes if n.id == "place/node/200"]
    assert stop.observations == 2 and math.isclose(stop.position.x, (100.0 + 2 * 101.0) / 3)


def test_the_map_layer_can_be_left_out(town_map):
    graph = make(town_map, map_layer={"streets": False, "places": False})
    graph.cycle(0.0)
    assert {n.kind for n in graph.nodes.values()} == {NodeKind.BUILDING}


def test_the_maps_small_objects_are_priors_only_with_the_flag_and_perception_refines_them(town_map):
    from services.graph.core import MapObjectPrior

    buildings, knowledge = town_map
    priors = [MapObjectPrior("node/900", "bench", (30.0, 8.0, 0.0), (1.8, 0.6, 0.9))]
    off = EmbodiedGraph(GraphCoreConfig(temporal_window=False), default_embedder(), TOWN, buildings, knowledge, priors)
    off.cycle(0.0)
    assert not [n for n in off.nodes.values() if n.kind == NodeKind.OBJECT]  # perception only, by default
    graph = make(town_map, map_layer={"object_priors": True})
    graph.seed_priors(priors)
    graph.cycle(0.0)
    (prior,) = [n for n in graph.nodes.values() if n.kind == NodeKind.OBJECT]
    assert prior.attributes["source"] == "map" and prior.attributes["map_id"] == "node/900"
    assert prior.observations == 0 and prior.last_seen is None
    # seen a metre off: the same bench, refined (the map's position counts as one sighting)
    graph.on_ego(EgoState(stamp=1.0, pose=Pose(x=30.0, y=-3.0), velocity=Vec3()))
    graph.on_objects(ObjectObservations(stamp=1.0, observations=[obs("bench", 31.0, 8.0, 1)]))
    graph.cycle(1.0)
    (seen,) = [n for n in graph.nodes.values() if n.kind == NodeKind.OBJECT]
    assert seen.id == prior.id and seen.observations == 1 and seen.position.x == pytest.approx(30.5)
    # restored, the prior is not seeded a second time
    restored = EmbodiedGraph.restore(graph.snapshot(), graph.config, default_embedder(), TOWN, buildings, knowledge,
                                     priors)
    assert restored.cycle(2.0) is None
    assert len([n for n in restored.nodes.values() if n.kind == NodeKind.OBJECT]) == 1


def test_a_graph_restored_on_a_changed_map_drops_what_the_map_no_longer_has(town_map):
    from shared.world.knowledge import MapKnowledge

    graph = make(town_map)
    graph.cycle(0.0)
    buildings, knowledge = town_map
    fewer = MapKnowledge(streets=[s for s in knowledge.streets if s.label != "Harbour Road"],
                         intersections=[c for c in knowledge.intersections if "harbour_road" not in c.id],
                         places=knowledge.places, routes=knowledge.routes)
    restored = EmbodiedGraph.restore(graph.snapshot(), graph.config, default_embedder(), TOWN, buildings, fewer)
    delta = restored.cycle(1.0)
    assert "street/harbour_road" in delta.removed_nodes and "intersection/harbour_road+main_street" in delta.removed_nodes
    assert not any(k[1] == "street/harbour_road" for k in restored.edges)
