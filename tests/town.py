"""A small town made in the test, where every spatial phrase has one right answer.

    Fifth Avenue (x = 0)            Harbour Road (x = 150)
          |   Art Museum    Town Hall    |  Harbour Office
          |   (Taidemuseo)  (Raatihuone) |
    ------+--------- Main Street (y = 0, Pääkatu) ---+-------
          |                  Library     |
          |

Objects (`OBJECTS`) are what perception would have mapped: post boxes at the corner and
elsewhere, benches in front of and behind the Town Hall and between the museum and the hall,
bins on either side of Main Street, a vending machine inside the library and one outside.
Stops: two on Main Street served by bus 4, one each way (to the Harbour, to the Airport).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from shared.geodesy import EnuFrame
from shared.messages import GraphNode, NodeKind, Vec3

TOWN = EnuFrame(60.1700, 24.9400)
# the same town on another continent, south of the equator and west of Greenwich: a map that
# is not Helsinki for the tests that run the stack on a second map
FAR_TOWN = EnuFrame(-34.9050, -56.1900)


def _feature(geometry_type, coordinates, fid=None, **props):
    f = {"type": "Feature", "geometry": {"type": geometry_type, "coordinates": coordinates}, "properties": props}
    if fid is not None:
        f["id"] = fid
    return f


BUILDINGS = {
    "Art Museum": (-80, 15, -40, 45),
    "Town Hall": (40, 15, 80, 45),
    "Library": (40, -45, 80, -15),
    "Harbour Office": (160, 60, 190, 90),
}

# (id, label, x, y)
OBJECTS = [
    ("object/1", "post box", 5.0, 5.0),        # at the corner of Main Street and Fifth Avenue
    ("object/2", "post box", -100.0, 5.0),     # on Main Street, far from any corner
    ("object/3", "post box", 5.0, 120.0),      # on Fifth Avenue
    ("object/4", "bench", 60.0, 8.0),          # in front of the Town Hall (its street side)
    ("object/5", "bench", 60.0, 55.0),         # behind the Town Hall
    ("object/6", "bench", -10.0, 30.0),        # between the Art Museum and the Town Hall
    ("object/7", "trash can", 60.0, -8.0),     # across Main Street from the Town Hall
    ("object/8", "trash can", 90.0, 8.0),      # on the Town Hall's side of the street
    ("object/9", "vending machine", 60.0, -30.0),   # inside the Library
    ("object/10", "vending machine", 100.0, -30.0),  # outside it
    ("object/11", "bench", 175.0, 50.0),       # by the Harbour Office, on Harbour Road
]


def write_town(directory, frame: EnuFrame = TOWN, name: str = "town.geojson") -> Path:
    """The town as a GeoJSON file in `directory`, its ENU origin at `frame`'s."""
    def lonlat(*xy):
        return [[float(v) for v in row] for row in frame.lonlat_from_xy(np.array(xy, float))]

    def _rect(x0, y0, x1, y1):
        return [lonlat((x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0))]

    def _point(x, y, fid=None, **props):
        return _feature("Point", lonlat((x, y))[0], fid, **props)

    features = [
        _feature("LineString", lonlat((-200, 0), (0, 0), (150, 0), (250, 0)), highway="residential",
                 name="Main Street", **{"name:fi": "Pääkatu"}),
        _feature("LineString", lonlat((0, -200), (0, 0), (0, 200)), highway="residential", name="Fifth Avenue"),
        _feature("LineString", lonlat((150, -200), (150, 0), (150, 200)), highway="tertiary", name="Harbour Road",
                 **{"name:fi": "Satamatie"}),
        _feature("Polygon", _rect(*BUILDINGS["Art Museum"]), name="Taidemuseo", building="yes", tourism="museum",
                 **{"name:en": "Art Museum", "name:sv": "Konstmuseet"}),
        _feature("Polygon", _rect(*BUILDINGS["Town Hall"]), name="Raatihuone", building="civic", amenity="townhall",
                 **{"name:en": "Town Hall", "name:sv": "Rådhuset"}),
        _feature("Polygon", _rect(*BUILDINGS["Library"]), name="Library", building="yes", amenity="library"),
        _feature("Polygon", _rect(*BUILDINGS["Harbour Office"]), name="Harbour Office", building="office"),
        _point(-20.0, 10.0, "node/100", amenity="cafe", name="Café Aalto"),
        _point(70.0, 30.0, "node/101", amenity="restaurant", name="Raatikellari", **{"name:en": "Town Hall Cellar"}),
        _point(100.0, 6.0, "node/200", highway="bus_stop", name="Raatihuone", **{"name:en": "Town Hall stop"}),
        _point(100.0, -6.0, "node/201", highway="bus_stop", name="Raatihuone", **{"name:en": "Town Hall stop"}),
        _point(155.0, 40.0, "node/202", highway="bus_stop", name="Satama", route_ref="7"),
        # two platforms of one square, one name a prefix of the other's
        _point(-60.0, 8.0, "node/203", highway="bus_stop", name="Kauppatori, laituri 1"),
        _point(-150.0, 8.0, "node/204", highway="bus_stop", name="Kauppatori, laituri 11"),
        # routes: no geometry of their own (the world loader would take a line for a path)
        {"type": "Feature", "id": "relation/4", "geometry": None,
         "properties": {"type": "route", "route": "bus", "ref": "4", "name": "4 Airport–Harbour", "from": "Airport",
                        "to": "Harbour", "stops": ["node/200"]}},
        {"type": "Feature", "id": "relation/5", "geometry": None,
         "properties": {"type": "route", "route": "bus", "ref": "4", "name": "4 Harbour–Airport", "from": "Harbour",
                        "to": "Airport", "stops": ["node/201"]}},
    ]
    path = Path(directory) / name
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    return path


def object_nodes() -> list[GraphNode]:
    return [GraphNode(id=i, kind=NodeKind.OBJECT, label=label, position=Vec3(x=x, y=y), observations=5,
                      attributes={"labels": [label]}) for i, label, x, y in OBJECTS]


def town_graph(directory):
    """The town's graph as the graph service publishes it (buildings, streets, corners and
    places from the map), with `OBJECTS` in it as perception would have mapped them."""
    from services.graph.config import GraphCoreConfig
    from services.graph.core import EmbodiedGraph, buildings_from_world
    from shared.embedding import default_embedder
    from shared.world import load_world
    from shared.world.knowledge import load_knowledge

    path = write_town(directory)
    world = load_world(path, origin=TOWN, synthetic_density=0)
    graph = EmbodiedGraph(GraphCoreConfig(), default_embedder(), TOWN, buildings_from_world(world),
                          load_knowledge(path, TOWN))
    graph.cycle(0.0)
    nodes = dict(graph.nodes)
    for node in object_nodes():
        nodes[node.id] = node
    return nodes, list(graph.edges.values())
