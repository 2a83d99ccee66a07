"""Spatial phrases parsed by the rules: a target, its relation to anchors, a transit route."""

from __future__ import annotations

import math

import pytest

from shared.spatial_phrases import clean, parse_spatial


@pytest.mark.parametrize(("text", "target", "kind", "anchors"), [
    ("take me to the post box at the corner of Main Street and Fifth Avenue", "post box", "corner",
     ["Main Street", "Fifth Avenue"]),
    ("the cafe on the corner of Aleksanterinkatu and Mikonkatu", "cafe", "corner", ["Aleksanterinkatu", "Mikonkatu"]),
    ("the kiosk at the intersection of Mannerheimintie & Kaivokatu", "kiosk", "corner", ["Mannerheimintie", "Kaivokatu"]),
    ("the bin across the road from the town hall", "bin", "across", ["town hall"]),
    ("the trash can opposite the Library", "trash can", "across", ["Library"]),
    ("go to the bench in front of the Town Hall", "bench", "front", ["Town Hall"]),
    ("the bench behind the Town Hall", "bench", "behind", ["Town Hall"]),
    ("the bench at the back of the museum", "bench", "behind", ["museum"]),
    ("the bench between the Art Museum and the Town Hall", "bench", "between", ["Art Museum", "Town Hall"]),
    ("the vending machine inside the library", "vending machine", "inside", ["library"]),
    ("the café in the Town Hall", "café", "inside", ["Town Hall"]),
    ("find the post box on Fifth Avenue", "post box", "on_street", ["Fifth Avenue"]),
    ("the hydrant next to Main Hall", "hydrant", "next_to", ["Main Hall"]),
    ("take me to the post box near the main library", "post box", "near", ["main library"]),
    ("the mailbox by the east gate", "mailbox", "near", ["east gate"]),
])
def test_each_relation_splits_the_target_from_its_anchors(text, target, kind, anchors):
    parsed = parse_spatial(text)
    assert parsed.target == target
    assert [(r.kind, r.anchors) for r in parsed.relations] == [(kind, anchors)]


def test_a_side_of_a_building_has_a_bearing():
    parsed = parse_spatial("find the bollard on the north side of Ministry of Defence")
    (relation,) = parsed.relations
    assert (parsed.target, relation.kind, relation.anchors) == ("bollard", "side", ["Ministry of Defence"])
    assert relation.bearing == pytest.approx(math.pi / 2)
    relation = parse_spatial("go to the bench south-west of the Library").relations[0]
    assert relation.anchors == ["Library"] and relation.bearing == pytest.approx(math.radians(225))


def test_the_corner_itself_has_no_target():
    parsed = parse_spatial("go to the corner of Main Street and Fifth Avenue")
    assert parsed.target == "" and parsed.relations[0].kind == "corner"
    parsed = parse_spatial("where Main Street meets Harbour Road")
    assert parsed.target == "" and parsed.relations[0].anchors == ["Main Street", "Harbour Road"]


@pytest.mark.parametrize(("text", "ref", "destination", "mode"), [
    ("the stop where I catch the 4 to the harbour", "4", "harbour", None),
    ("take me to the stop for the 4 to the Airport", "4", "Airport", None),
    ("the tram stop for the 6 towards Arabia", "6", "Arabia", None),
    ("the stop for bus 550", "550", None, "bus"),
    ("take me where I catch the 7", "7", None, None),
    ("the station for the P train", "P", None, None),
])
def test_a_transit_line_is_a_route_wanted_at_a_stop(text, ref, destination, mode):
    parsed = parse_spatial(text)
    assert parsed.route is not None and not parsed.relations
    assert (parsed.route.ref, parsed.route.destination, parsed.route.mode) == (ref, destination, mode)
    assert "stop" in parsed.target or "station" in parsed.target


@pytest.mark.parametrize("text", ["the art museum", "Bank of Finland Museum", "take me to Ateneum", "the library",
                                  "head for the bench", "a stop for a coffee"])
def test_names_and_plain_goals_have_no_relation(text):
    parsed = parse_spatial(text)
    assert not parsed.spatial, parsed


def test_the_command_and_the_article_are_not_the_target():
    assert clean("Please take me to the bench.") == "bench"
    assert clean("I want to go to a cafe") == "cafe"
    assert parse_spatial("near the library").relations == []  # no target before it: no relation


@pytest.mark.parametrize(("text", "target", "kind", "anchors"), [
    ("is there a post box near Ateneum? take me there", "post box", "near", ["Ateneum"]),
    ("Is there an ATM by the station? I'd like to go to it", "ATM", "near", ["station"]),
    ("is there a bench on Kaivokatu? take me there, please", "bench", "on_street", ["Kaivokatu"]),
    ("the lamp post where Vilhonkatu meets Mikonkatu, please", "lamp post", "corner", ["Vilhonkatu", "Mikonkatu"]),
    ("go to the bollard across Kaivokatu from the Pystygrilli", "bollard", "across", ["Pystygrilli", "Kaivokatu"]),
    ("find the hydrant on the other side of Mikonkatu from the theatre", "hydrant", "across", ["theatre", "Mikonkatu"]),
    ("the bin across the road from the town hall", "bin", "across", ["town hall"]),
])
def test_questions_and_named_streets_across(text, target, kind, anchors):
    query = parse_spatial(text)
    assert query.target == target and [r.kind for r in query.relations] == [kind]
    assert query.relations[0].anchors == anchors


def test_a_question_is_read_as_the_order_it_means():
    from shared.spatial_phrases import normalise

    assert normalise("where is Ateneum? take me there") == "Ateneum"
    assert normalise("can you take me to the library?") == "can you take me to the library"
    assert normalise("where do I catch the bus 64 to Pakila? take me to the stop") == "the stop where I catch the bus 64 to Pakila"
    query = parse_spatial("where do I catch the bus 64 to Pakila? take me to the stop")
    assert query.route is not None and query.route.ref == "64" and query.route.destination == "Pakila"
    # a question that is not a request keeps what follows it
    assert normalise("is it far? the bench near the hall") == "is it far? the bench near the hall"
