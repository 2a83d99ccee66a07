"""Spatial phrases resolved on a small town where each has one right answer: corners, streets,
across the street, in front of and behind, between, inside, near, and transit routes with
their direction; the answer says which anchors and relations it used."""

from __future__ import annotations

import math

import pytest
from shapely.geometry import Point, box

from services.retrieval.core import GraphView, Retriever
from services.retrieval.spatial import Shapes, search_tour
from shared.llm import EmbeddedModel
from shared.llm_chat import ChatModel, LLMSettings
from tests.shared.openai_stub import running_stub
from tests.town import town_graph

ROBOT = (0.0, -20.0)  # on Fifth Avenue, south of Main Street


@pytest.fixture(scope="module")
def view(tmp_path_factory):
    nodes, edges = town_graph(tmp_path_factory.mktemp("town"))
    return GraphView(nodes, edges)


@pytest.fixture(scope="module")
def embedded():
    return EmbeddedModel()


@pytest.mark.parametrize(("query", "expected", "words"), [
    ("take me to the post box at the corner of Main Street and Fifth Avenue", "object/1",
     "from the corner of Main Street and Fifth Avenue"),
    ("the post box on Fifth Avenue", "object/1", "on Fifth Avenue"),
    ("the bin across the street from the Town Hall", "object/7", "across Main Street from Town Hall (Raatihuone)"),
    ("the bench in front of the Town Hall", "object/4", "in front of Town Hall (Raatihuone)"),
    ("the bench behind the Town Hall", "object/5", "behind Town Hall (Raatihuone)"),
    ("the bench between the Art Museum and the Town Hall", "object/6", "between Art Museum (Taidemuseo) and Town Hall"),
    ("the vending machine inside the library", "object/9", "inside Library"),
    ("the bench near the Harbour Office", "object/11", "from Harbour Office"),
    ("the bench next to Raatihuone", "object/4", "next to Town Hall (Raatihuone)"),
    ("the bench on the north side of the Town Hall", "object/5", "north of Town Hall (Raatihuone)"),
    ("go to the bin across Main Street from the Town Hall", "object/7", "across Main Street from Town Hall (Raatihuone)"),
    ("is there a bench near the Harbour Office? take me there", "object/11", "from Harbour Office"),
])
async def test_each_relation_picks_the_one_right_object_and_says_how(view, embedded, query, expected, words):
    answer = await Retriever().query(view, query, embedded, k=3, location=ROBOT)
    assert answer.hits and answer.hits[0].node_id == expected, [(h.node_id, h.score) for h in answer.hits]
    assert words in answer.summary, answer.summary
    assert answer.spatial["relations"] and answer.spatial["anchors"]


async def test_the_post_box_far_along_the_street_is_not_at_the_corner(view, embedded):
    answer = await Retriever().query(view, "the post box at the corner of Main Street and Fifth Avenue", embedded, k=3)
    ranked = [h.node_id for h in answer.hits]
    assert ranked[0] == "object/1" and "object/2" not in ranked[:1]


async def test_a_street_is_found_by_its_name_in_another_language(view, embedded):
    answer = await Retriever().query(view, "the post box on Pääkatu", embedded, k=3)
    assert answer.spatial["anchors"][0]["node_id"] == "street/main_street"
    assert answer.hits[0].node_id in ("object/1", "object/2")


async def test_the_corner_itself_is_the_goal_when_nothing_else_is_asked(view, embedded):
    answer = await Retriever().query(view, "go to the corner of Main Street and Harbour Road", embedded, k=3)
    assert answer.hits[0].node_id == "intersection/harbour_road+main_street"
    assert answer.hits[0].kind == "intersection"


@pytest.mark.parametrize(("query", "stop", "route"), [
    ("the stop where I catch the 4 to the harbour", "place/node/200", "bus 4 to Harbour"),
    ("take me to the stop for the 4 to the Airport", "place/node/201", "bus 4 to Airport"),
    ("the stop for the 7", "place/node/202", "line 7"),
])
async def test_a_stop_is_found_by_the_line_and_the_direction_that_serve_it(view, embedded, query, stop, route):
    answer = await Retriever().query(view, query, embedded, k=3, location=ROBOT)
    assert answer.hits[0].node_id == stop
    assert route in answer.summary or answer.summary.endswith("7"), answer.summary


async def test_a_line_no_stop_serves_says_so(view, embedded):
    answer = await Retriever().query(view, "the stop for the 99", embedded, k=3)
    assert not answer.hits and "no stop on the map is served by line 99" in answer.reasons


async def test_an_anchor_that_is_not_a_street_where_a_street_is_needed_still_resolves_to_a_street(view, embedded):
    answer = await Retriever().query(view, "the post box on the Town Hall", embedded, k=3)
    assert answer.spatial["anchors"][0]["node_id"].startswith("street/")


async def test_places_and_names_in_every_language_are_found_without_a_relation(view, embedded):
    for query, expected in (("the cafe", "place/node/100"), ("Taidemuseo", None), ("the art museum", None),
                            ("Raatikellari", "place/node/101")):
        answer = await Retriever().query(view, query, embedded, k=3)
        label = view.nodes[answer.hits[0].node_id].label
        assert answer.hits[0].node_id == expected if expected else label == "Art Museum", (query, label)


async def test_a_chat_model_reads_the_phrase_in_one_structured_call(view, embedded):
    settings = LLMSettings(backend="llamacpp", model="stub", base_url="")
    with running_stub("ok") as stub:
        model = ChatModel(settings.model_copy(update={"base_url": stub.base_url}), embedded)
        try:
            answer = await Retriever().query(view, "the bin across the street from the Town Hall", model, k=3)
        finally:
            await model.aclose()
        (parse,) = stub.bodies_of("spatial_query")
    assert '"instruction"' in parse["messages"][-1]["content"] and not answer.degraded
    assert answer.spatial["relations"][0]["kind"] == "across"
    assert answer.calls == len(stub.bodies())


async def test_a_chat_model_that_answers_out_of_the_schema_falls_back_to_the_rules(view, embedded):
    settings = LLMSettings(backend="llamacpp", model="stub", base_url="")
    with running_stub("content") as stub:
        stub.content = '{"target": "bin", "relations": [{"kind": "between", "anchors": ["Town Hall"], "bearing": null}], "route": null}'
        model = ChatModel(settings.model_copy(update={"base_url": stub.base_url}), embedded)
        try:
            answer = await Retriever().query(view, "the bin across the street from the Town Hall", model, k=3)
        finally:
            await model.aclose()
    assert answer.degraded and any("read by rules" in r and "between needs 2 anchors" in r for r in answer.reasons)
    assert answer.spatial["relations"][0]["kind"] == "across"  # the rules' reading


async def test_streets_that_meet_without_a_corner_node_meet_where_their_lines_touch(embedded):
    # the map drew the two streets without a shared vertex: the corner is where they come together
    from shared.messages import GraphNode, NodeKind, Vec3

    def street(node_id, label, xy):
        return GraphNode(id=node_id, kind=NodeKind.STREET, label=label, position=Vec3(x=xy[0][0], y=xy[0][1]),
                         attributes={"names": [label], "line_xy": [v for p in xy for v in p], "line_parts": [2]})

    nodes = {n.id: n for n in (
        street("street/a", "Alpha Street", [(-100.0, 0.0), (100.0, 0.0)]),
        street("street/b", "Beta Street", [(0.0, 3.0), (0.0, 100.0)]),
        GraphNode(id="object/1", kind=NodeKind.OBJECT, label="post box", position=Vec3(x=4.0, y=5.0),
                  attributes={"labels": ["post box"]}),
        GraphNode(id="object/2", kind=NodeKind.OBJECT, label="post box", position=Vec3(x=80.0, y=5.0),
                  attributes={"labels": ["post box"]}))}
    answer = await Retriever().query(GraphView(nodes, []), "the post box at the corner of Alpha Street and Beta Street",
                                     embedded, k=2)
    assert answer.hits[0].node_id == "object/1"


async def test_an_object_called_by_the_words_asked_for_is_that_thing_whatever_its_embedding(embedded):
    """A cone the detector named "safety cone", "pylon", "road cone" and "traffic cone" (the
    sentence embedding of those together scores below a street sign for "traffic cone"), the
    sign nearer: the words asked for, among its labels, make the cone the answer."""
    from shared.messages import GraphNode, NodeKind, Vec3

    nodes = {n.id: n for n in (
        GraphNode(id="street/a", kind=NodeKind.STREET, label="Alpha Street", position=Vec3(x=-100.0, y=0.0),
                  attributes={"names": ["Alpha Street"], "line_xy": [-100.0, 0.0, 100.0, 0.0], "line_parts": [2]}),
        GraphNode(id="object/1", kind=NodeKind.OBJECT, label="safety cone", position=Vec3(x=20.0, y=4.0),
                  attributes={"labels": ["safety cone", "pylon", "road cone", "traffic cone"],
                              "label_counts": [13, 12, 12, 10]}),
        GraphNode(id="object/2", kind=NodeKind.OBJECT, label="street sign", position=Vec3(x=2.0, y=3.0),
                  attributes={"labels": ["street sign", "sign post", "road sign"], "label_counts": [27, 16, 13]}))}
    view = GraphView(nodes, [])
    for text in ("the traffic cone on Alpha Street", "take me to the traffic cone"):
        answer = await Retriever().query(view, text, embedded, k=2, location=(0.0, -2.0))
        assert answer.hits[0].node_id == "object/1", (text, [(h.node_id, h.relevance) for h in answer.hits])
        assert answer.hits[0].relevance >= 0.85
    # not a word of it among the labels: the embedding alone, as before
    answer = await Retriever().query(view, "the traffic sign on Alpha Street", embedded, k=2, location=(0.0, -2.0))
    assert answer.hits[0].node_id == "object/2"


async def test_a_place_is_found_by_what_it_is_when_its_name_drowns_the_words(embedded):
    """"The bus shelter": the stop's text ("Rautatientori, bus stop") scores 0.70 for it, as a
    rubbish bin does; the stop's kind alone ("bus stop") 0.90. The stop is the answer, the bin
    nearer the robot and the anchor."""
    from shared.messages import GraphNode, NodeKind, Vec3

    nodes = {n.id: n for n in (
        GraphNode(id="building/grill", kind=NodeKind.BUILDING, label="Helsingin Pystygrilli", position=Vec3(x=0.0, y=0.0),
                  attributes={"names": ["Helsingin Pystygrilli"], "building_kind": "kiosk"}),
        GraphNode(id="place/stop", kind=NodeKind.PLACE, label="Rautatientori", position=Vec3(x=12.0, y=-4.0),
                  attributes={"names": ["Rautatientori", "Järnvägstorget"], "place_kind": "bus stop"}),
        GraphNode(id="object/bin", kind=NodeKind.OBJECT, label="rubbish bin", position=Vec3(x=4.0, y=-3.0),
                  attributes={"labels": ["rubbish bin"]}),
        GraphNode(id="object/dock", kind=NodeKind.OBJECT, label="bike rental dock", position=Vec3(x=6.0, y=-6.0),
                  attributes={"labels": ["bike rental dock", "bike-share station"]}))}
    view = GraphView(nodes, [])
    for text in ("go to the bus shelter near Helsingin Pystygrilli", "the bus shelter"):
        answer = await Retriever().query(view, text, embedded, k=3, location=(3.0, -8.0))
        assert answer.hits[0].node_id == "place/stop", (text, [(h.node_id, h.relevance) for h in answer.hits])
    # a name asked for is still the name: the kind scored alone does not make every stop it
    nodes["place/other"] = GraphNode(id="place/other", kind=NodeKind.PLACE, label="Kaisaniemi", position=Vec3(x=-5.0, y=-8.0),
                                     attributes={"names": ["Kaisaniemi"], "place_kind": "bus stop"})
    answer = await Retriever().query(GraphView(nodes, []), "the Kaisaniemi bus stop", embedded, k=3, location=(3.0, -8.0))
    assert answer.hits[0].node_id == "place/other"


async def test_a_thing_named_after_a_kind_of_place_is_that_thing_not_the_place(embedded):
    """"The cafe table close to the shopping centre": a cafe's kind alone ("cafe") scores 0.85
    for it, more than the cafe table the camera saw 7 times (0.83 with its evidence), so the
    robot went to the cafe (the changed world's medium-005: 64 m off). The kind's words before
    another noun do not stand for the place; "take me to the cafe" still finds it, the table nearer."""
    from services.retrieval.core import modifies
    from shared.messages import GraphNode, NodeKind, Vec3

    nodes = {n.id: n for n in (
        GraphNode(id="building/mall", kind=NodeKind.BUILDING, label="Kauppakeskus Citycenter", position=Vec3(x=0.0, y=0.0),
                  attributes={"names": ["Kauppakeskus Citycenter"], "building_kind": "retail"}),
        GraphNode(id="place/cafe", kind=NodeKind.PLACE, label="Espresso House", position=Vec3(x=10.0, y=10.0),
                  attributes={"names": ["Espresso House"], "place_kind": "cafe"}),
        GraphNode(id="object/table", kind=NodeKind.OBJECT, label="outdoor cafe table", position=Vec3(x=20.0, y=-8.0),
                  observations=7, attributes={"labels": ["outdoor cafe table", "cafe table", "bistro table"],
                                              "label_counts": [3, 2, 2]}))}
    view = GraphView(nodes, [])
    answer = await Retriever().query(view, "navigate to the cafe table close to Kauppakeskus Citycenter", embedded, k=2,
                                     location=(-10.0, -10.0))
    assert answer.hits[0].node_id == "object/table", [(h.node_id, h.relevance) for h in answer.hits]
    answer = await Retriever().query(view, "take me to the cafe", embedded, k=2, location=(30.0, -20.0))
    assert answer.hits[0].node_id == "place/cafe", [(h.node_id, h.relevance) for h in answer.hits]
    assert modifies("cafe", "cafe table") and modifies("parking", "the parking meter by the gate")
    assert modifies("bus stop", "bus stop sign") and not modifies("bus stop", "the bus stop, please")
    assert not modifies("cafe", "the cafe near the station") and not modifies("cafe", "take me to the cafe")
    assert not modifies("bus stop", "the bus shelter") and not modifies("", "cafe")


async def test_beside_a_building_the_right_kind_30_m_off_beats_another_kind_at_its_wall(tmp_path, embedded):
    # as the task maker says it: "beside" is within 30 m of the outline (the Library's south
    # wall is at y = -45)
    from shared.messages import GraphNode, NodeKind, Vec3

    nodes, edges = town_graph(tmp_path)
    for node_id, label, y in (("object/sign", "road sign", -74.0), ("object/dock", "city bike station", -49.0)):
        nodes[node_id] = GraphNode(id=node_id, kind=NodeKind.OBJECT, label=label, position=Vec3(x=60.0, y=y),
                                   observations=5, attributes={"labels": [label]})
    beside = GraphView(nodes, edges)
    answer = await Retriever().query(beside, "head for the street sign beside the Library", embedded, k=3,
                                     location=(60.0, -60.0))
    assert answer.hits[0].node_id == "object/sign", [(h.label, h.score) for h in answer.hits]
    assert "next to Library (29 m)" in answer.summary


@pytest.mark.parametrize(("query", "anchor", "where"), [
    ("the newspaper box on the north side of the Town Hall", "building/way/", (60.0, 47.0)),
    ("the newspaper box near the Harbour Office", "building/way/", None),
])
async def test_nothing_of_the_kind_by_the_anchor_sends_the_robot_to_the_anchor_to_look(view, embedded, query, anchor, where):
    # the town has no newspaper box: the best of what stands there is no answer to it
    answer = await Retriever().query(view, query, embedded, k=3, location=ROBOT)
    hit = answer.hits[0]
    assert hit.kind == "building" and hit.node_id == answer.spatial["anchors"][0]["node_id"], answer.hits
    assert hit.relevance == 0.0 and hit.score == 0.0
    assert "no newspaper box mapped" in answer.summary and answer.summary in answer.reasons
    if where is not None:  # just outside the side asked for
        assert hit.x == pytest.approx(where[0], abs=20.0) and hit.y == pytest.approx(where[1], abs=0.5)
    else:
        node = view.nodes[hit.node_id]
        assert (hit.x, hit.y) == (node.position.x, node.position.y)
    assert len(answer.hits) > 1 and all(h.node_id != hit.node_id for h in answer.hits[1:])  # the others, after it
    # and where to look next should nothing turn up there: round the outline, 3 m out
    outline = Shapes(view).of(hit.node_id)
    assert len(hit.search) >= 2
    assert all(outline.distance(Point(p)) == pytest.approx(3.0, abs=0.3) for p in hit.search)
    if where is not None:  # only along the side asked for
        assert all(p[1] > outline.centroid.y for p in hit.search)


async def test_once_one_is_mapped_there_it_is_the_answer_and_the_goal_follows_it(tmp_path, embedded):
    from services.retrieval.goals import GoalRecord, better_target
    from shared.messages import GraphNode, NodeKind, Vec3

    nodes, edges = town_graph(tmp_path)
    query = "the newspaper box on the north side of the Town Hall"
    first = (await Retriever().query(GraphView(nodes, edges), query, embedded, k=3, location=ROBOT)).hits[0]
    nodes["object/news"] = GraphNode(id="object/news", kind=NodeKind.OBJECT, label="newspaper box",
                                     position=Vec3(x=70.0, y=52.0), observations=6, attributes={"labels": ["newspaper box"]})
    answer = await Retriever().query(GraphView(nodes, edges), query, embedded, k=3, location=ROBOT)
    assert answer.hits[0].node_id == "object/news" and "no newspaper box" not in answer.summary
    record = GoalRecord(goal_id="g", instruction=query, state="navigating", created=0.0, updated=0.0,
                        target={"node_id": first.node_id, "x": first.x, "y": first.y, "score": first.score,
                                "relevance": first.relevance}, answer={})
    assert better_target(record, answer.hits, margin=0.05).node_id == "object/news"


def test_the_places_to_look_round_a_building_go_round_it_from_the_nearest_and_a_side_keeps_to_that_side():
    block = box(0.0, 0.0, 40.0, 20.0)  # 40 x 20 m: 139 m round, 3 m out
    tour = search_tour(block, (20.0, -3.0), offset_m=3.0, spacing_m=12.0)
    assert len(tour) == 11  # 12 places 11.6 m apart, the one at the robot left out
    assert all(block.distance(Point(p)) == pytest.approx(3.0, abs=0.05) for p in tour)
    assert math.dist(tour[0], (20.0, -3.0)) < 12.0  # it starts beside the robot
    steps = [math.dist(a, b) for a, b in zip(tour, tour[1:], strict=False)]
    assert max(steps) < 12.0  # and walks round: no jump across the building
    # arriving from the west it goes on eastward round it, from the east westward
    for came_from, east in (((-10.0, -3.0), True), ((50.0, -3.0), False)):
        way = search_tour(block, (20.0, -3.0), offset_m=3.0, spacing_m=12.0, coming_from=came_from)
        assert (way[0][0] > 20.0) is east and max(math.dist(a, b) for a, b in zip(way, way[1:], strict=False)) < 12.0
    north = search_tour(block, (20.0, 23.0), offset_m=3.0, spacing_m=12.0, bearing=math.pi / 2)
    assert north and all(p[1] > 10.0 for p in north) and len(north) < len(tour)
    assert search_tour(Point(0.0, 0.0), (5.0, 5.0), 3.0, 12.0) == []  # no outline: nowhere to go round


async def test_the_kind_asked_for_is_looked_for_by_the_anchor_when_the_best_ranked_is_not_it(embedded):
    """"The cafe table next to the mall", no cafe table mapped: the metro entrance at the mall's
    wall ranks first on nearness, a cafe 35 m off scores as relevant as the kind asked for
    (0.80) but ranks lower. The best-ranked is no cafe table: the goal is the mall, to look
    (the changed world's small-002 went to the metro entrance, 34 m from the new table)."""
    from shared.messages import GraphNode, NodeKind, Vec3

    nodes = {n.id: n for n in (
        GraphNode(id="building/mall", kind=NodeKind.BUILDING, label="Kauppakeskus Citycenter", position=Vec3(x=0.0, y=0.0),
                  attributes={"names": ["Kauppakeskus Citycenter"], "building_kind": "retail"}),
        GraphNode(id="place/metro", kind=NodeKind.PLACE, label="metro entrance", position=Vec3(x=3.0, y=0.0),
                  attributes={"names": ["metro entrance"], "place_kind": "subway_entrance"}),
        GraphNode(id="place/cafe", kind=NodeKind.PLACE, label="Espresso House", position=Vec3(x=35.0, y=0.0),
                  attributes={"names": ["Espresso House"], "place_kind": "cafe"}))}
    answer = await Retriever().query(GraphView(nodes, []), "take me to the cafe table next to Kauppakeskus Citycenter",
                                     embedded, k=3, location=(-10.0, -10.0))
    ranked = [(h.node_id, h.relevance) for h in answer.hits]
    assert answer.hits[0].node_id == "building/mall" and answer.hits[0].relevance == 0.0, ranked
    assert [h.node_id for h in answer.hits[1:]] == ["place/metro", "place/cafe"], ranked
    assert answer.hits[2].relevance >= 0.78 and "no cafe table mapped" in answer.summary


async def test_nothing_mapped_at_all_by_the_anchor_sends_the_robot_there_to_look(tmp_path, embedded):
    """"The bicycle rack next to the Harbour Office" on a map where the robot has mapped
    nothing by it yet (a town it has barely driven): no candidate at all in reach. The goal is
    the anchor, to look for one there, not a 409 "nothing answers" (as with something of
    another kind in reach)."""
    nodes, edges = town_graph(tmp_path)
    # the bench and the stop by the Harbour Office (160..190, 60..90) gone: nothing stands by it
    for node_id in [n for n, node in nodes.items() if node.kind.value in ("object", "place") and node.position
                    and math.dist((node.position.x, node.position.y), (175.0, 75.0)) < 60.0]:
        del nodes[node_id]
    edges = [e for e in edges if e.source in nodes and e.target in nodes]
    view = GraphView(nodes, edges)
    answer = await Retriever().query(view, "take me to the bicycle rack next to the Harbour Office", embedded, k=3,
                                     location=ROBOT)
    assert "nothing mapped next to Harbour Office" in answer.reasons
    hit = answer.hits[0]
    assert view.nodes[hit.node_id].label == "Harbour Office" and hit.relevance == 0.0
    assert "no bicycle rack mapped" in answer.summary and len(hit.search) >= 2


async def test_a_name_spelled_whole_beats_a_name_that_is_its_first_part(view, embedded):
    """"Kauppatori, laituri 11" is not "Kauppatori, laituri 1", nearer as that one is."""
    answer = await Retriever().query(view, "take me to the Kauppatori, laituri 11 bus stop", embedded, k=3, location=ROBOT)
    assert answer.hits[0].node_id == "place/node/204", [(h.node_id, h.score) for h in answer.hits]
    answer = await Retriever().query(view, "take me to Kauppatori, laituri 1", embedded, k=3, location=ROBOT)
    assert answer.hits[0].node_id == "place/node/203", [(h.node_id, h.score) for h in answer.hits]


def town_with_stops(directory, *stops: tuple[str, float, float, list[str]]) -> GraphView:
    """The town's graph with more stops: (id, x, y, names), the first name its label."""
    from shared.messages import GraphNode, NodeKind, Vec3

    nodes, edges = town_graph(directory)
    for node_id, x, y, names in stops:
        nodes[node_id] = GraphNode(id=node_id, kind=NodeKind.PLACE, label=names[0], position=Vec3(x=x, y=y),
                                   attributes={"names": names, "place_kind": "bus stop"})
    return GraphView(nodes, edges)


async def ranked_first(view: GraphView, query: str, embedded) -> str:
    answer = await Retriever().query(view, query, embedded, k=3, location=ROBOT)
    return answer.hits[0].node_id


async def test_a_name_inside_a_longer_name_asked_for_is_not_the_goal(tmp_path, embedded):
    """"Kauppatori, laituri 11" spelled out: not the stop called "Kauppatori" alone, nearer."""
    wider = town_with_stops(tmp_path, ("place/node/299", -5.0, -15.0, ["Kauppatori"]))
    assert await ranked_first(wider, "take me to the Kauppatori, laituri 11 bus stop", embedded) == "place/node/204"
    assert await ranked_first(wider, "take me to Kauppatori", embedded) == "place/node/299"


async def test_a_stop_named_and_numbered_is_that_one_of_the_stops_of_its_name(tmp_path, embedded):
    wider = town_with_stops(tmp_path, ("place/node/310", -20.0, -6.0, ["Kauppahalli", "2040"]),
                            ("place/node/311", -120.0, -6.0, ["Kauppahalli", "2041"]))
    assert await ranked_first(wider, "go to the Kauppahalli bus stop, number 2041", embedded) == "place/node/311"


async def test_a_building_asked_for_by_its_kind_on_a_street_is_the_building(view, embedded):
    """"The museum on Main Street": the Art Museum, whose front is on the street (its centre is
    30 m from it), not a thing on the street."""
    answer = await Retriever().query(view, "take me to the museum on Main Street", embedded, k=3, location=ROBOT)
    assert view.nodes[answer.hits[0].node_id].label == "Art Museum", [(h.node_id, h.label, h.score) for h in answer.hits]
    assert "on Main Street" in answer.summary
    # a thing still wins where the thing is asked for
    answer = await Retriever().query(view, "the post box on Fifth Avenue", embedded, k=3, location=ROBOT)
    assert answer.hits[0].node_id == "object/1"
