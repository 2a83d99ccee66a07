"""JSON and GeoJSON exports of the graph, and `causalnav graph --store` that writes them."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from services.graph.store import GraphStore
from shared.cli import app
from shared.graph_export import to_geojson, to_json
from shared.messages import GraphDelta, GraphSnapshot
from tests.services.graph.test_core import LIBRARY, drive_past_benches, make


def built() -> GraphSnapshot:
    graph = make()
    drive_past_benches(graph)
    return graph.snapshot()


def test_geojson_places_nodes_as_points_buildings_as_footprints_and_edges_as_lines():
    snapshot = built()
    doc = to_geojson(snapshot)
    assert doc["type"] == "FeatureCollection" and doc["properties"]["seq"] == snapshot.seq
    by_kind: dict[str, list] = {}
    for f in doc["features"]:
        by_kind.setdefault(f["geometry"]["type"], []).append(f)
    (building,) = [f for f in by_kind["Polygon"]]
    assert building["id"] == LIBRARY.id and building["properties"]["label"] == "Kaisa-talo"
    ring = building["geometry"]["coordinates"][0]
    assert ring[0] == ring[-1] and all(24.9 < lon < 25.0 and 60.2 < lat < 60.21 for lon, lat in ring)
    points = {f["id"]: f for f in by_kind["Point"]}
    objects = [f for f in points.values() if f["properties"]["kind"] == "object"]
    assert len(objects) == 4 and all("labels" in f["properties"] for f in objects)
    lon, lat = objects[0]["geometry"]["coordinates"]
    assert 24.9 < lon < 25.0 and 60.2 < lat < 60.21  # [lon, lat], as GeoJSON wants
    lines = by_kind["LineString"]
    assert {f["properties"]["kind"] for f in lines} >= {"ego_ego", "seen_from", "cluster_child"}
    json.dumps(doc)  # plain JSON all the way down


def test_json_has_every_node_and_edge():
    snapshot = built()
    doc = json.loads(json.dumps(to_json(snapshot)))
    assert len(doc["nodes"]) == len(snapshot.nodes) and len(doc["edges"]) == len(snapshot.edges)
    assert GraphSnapshot(seq=doc["seq"], nodes=doc["nodes"], edges=doc["edges"]).nodes == snapshot.nodes


def test_the_cli_exports_a_store_file(tmp_path):
    snapshot = built()
    path = tmp_path / "graph.sqlite"
    with GraphStore(path) as store:
        store.commit(GraphDelta(seq=1, upserted_nodes=snapshot.nodes, upserted_edges=snapshot.edges))
    out = tmp_path / "graph.geojson"
    result = CliRunner().invoke(app, ["graph", "--store", str(path), "--format", "geojson", "-o", str(out)])
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert sum(f["properties"].get("kind") == "object" for f in doc["features"]) == 4
    bad = CliRunner().invoke(app, ["graph", "--store", str(tmp_path / "missing.sqlite")])
    assert bad.exit_code != 0 and "no such file" in bad.output
