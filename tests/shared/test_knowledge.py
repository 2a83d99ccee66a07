"""The map's knowledge: streets, corners, places and routes, from a small town and from the
bundled Helsinki extract."""

from __future__ import annotations

import math

import pytest

from shared.world.knowledge import (
    PointRecord,
    WayRecord,
    build_knowledge,
    load_knowledge,
    place_kind,
)
from tests.town import TOWN, write_town


@pytest.fixture
def town(tmp_path):
    return load_knowledge(write_town(tmp_path), TOWN)


def test_named_ways_become_streets_with_every_name(town):
    streets = {s.label: s for s in town.streets}
    assert set(streets) == {"Main Street", "Fifth Avenue", "Harbour Road"}
    assert streets["Main Street"].names["name:fi"] == "Pääkatu"
    assert streets["Main Street"].distance_to(60.0, 8.0) == pytest.approx(8.0, abs=0.01)


def test_streets_that_share_a_vertex_meet_at_a_corner(town):
    corners = {c.label: c for c in town.intersections}
    assert set(corners) == {"Fifth Avenue & Main Street", "Harbour Road & Main Street"}
    x, y = corners["Harbour Road & Main Street"].xy
    assert math.hypot(x - 150.0, y) < 0.01


def test_places_keep_their_names_and_the_english_one_is_shown(town):
    places = {p.id: p for p in town.places}
    assert places["place/node/101"].label == "Town Hall Cellar"
    assert places["place/node/101"].names["name"] == "Raatikellari"
    assert places["place/node/100"].kind == "cafe"


def test_stops_carry_the_routes_that_serve_them_with_their_direction(town):
    places = {p.id: p for p in town.places}
    # the two platforms of one name are two stops, one each way
    assert [r.words() for r in places["place/node/200"].routes] == ["bus 4 to Harbour"]
    assert [r.words() for r in places["place/node/201"].routes] == ["bus 4 to Airport"]
    assert [r.ref for r in places["place/node/202"].routes] == ["7"]  # from its route_ref tag


def test_a_stop_position_joins_the_platform_of_its_name():
    points = [PointRecord("node/1", {"highway": "bus_stop", "public_transport": "platform", "name": "Kamppi"}, (0.0, 0.0)),
              PointRecord("node/2", {"public_transport": "stop_position", "name": "Kamppi"}, (6.0, 0.0)),
              PointRecord("node/3", {"public_transport": "stop_position", "name": "Kamppi"}, (300.0, 0.0))]
    places = build_knowledge([], points).places
    assert [(p.id, p.osm_ids) for p in places] == [("place/node/1", ("node/1", "node/2")),
                                                   ("place/node/3", ("node/3",))]


def test_a_dual_carriageway_crossing_is_one_corner_and_a_far_one_another():
    import numpy as np
    a = WayRecord({"highway": "primary", "name": "A"}, np.array([[-100, 0], [0, 0], [10, 0], [500, 0]], float), [1, 2, 3, 9])
    b = WayRecord({"highway": "primary", "name": "B"}, np.array([[0, -50], [0, 0], [10, 0], [10, 50]], float), [4, 2, 3, 5])
    c = WayRecord({"highway": "primary", "name": "B"}, np.array([[500, 0], [500, 50]], float), [9, 6])
    corners = build_knowledge([a, b, c], []).intersections
    assert [(k.id, round(k.xy[0])) for k in corners] == [("intersection/a+b", 5), ("intersection/a+b#2", 500)]


def test_what_a_map_point_is():
    assert place_kind({"amenity": "cafe"}) == "cafe"
    assert place_kind({"shop": "bakery"}) == "bakery"
    assert place_kind({"shop": "florist"}) == "florist shop"
    assert place_kind({"railway": "tram_stop"}) == "tram stop"
    assert place_kind({"amenity": "bench"}) is None


def test_helsinki_has_streets_corners_places_and_routes():
    from shared.world import load_world

    world = load_world(None, synthetic_density=0)
    knowledge = load_knowledge(None, world.frame)
    counts = knowledge.counts()
    assert counts["streets"] > 50 and counts["intersections"] > 100 and counts["routes"] > 100
    labels = {s.label for s in knowledge.streets}
    assert {"Aleksanterinkatu", "Mannerheimintie"} <= labels
    assert any(c.label == "Aleksanterinkatu & Mikonkatu" for c in knowledge.intersections)
    museums = [p for p in knowledge.places if p.kind == "museum"]
    assert any(p.names.get("name:en") == "Amos Anderson Art Museum" for p in museums)
    hakaniemi = next(p for p in knowledge.places if p.label == "Hakaniemi" and p.kind == "tram stop")
    assert any(r.ref == "6" for r in hakaniemi.routes)
