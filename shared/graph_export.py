"""The Embodied Graph as files other tools read: JSON (everything, as on the bus) and GeoJSON
(for QGIS, geojson.io, Leaflet, kepler.gl).

GeoJSON puts every node that has a WGS84 position on the map as a Point — buildings as their
footprint Polygon — with its id, kind, label, level and attributes as properties, and every
edge whose two ends are placed as a LineString (`kind` tells ego_ego trajectory segments from
cluster_child and seen_from links). Coordinates are `[lon, lat]`, as GeoJSON wants.
"""

from __future__ import annotations

from typing import Any

from shared.messages import GraphNode, GraphSnapshot

FOOTPRINT = "footprint_lonlat"


def to_json(snapshot: GraphSnapshot) -> dict[str, Any]:
    """The whole graph, node and edge fields as the bus carries them (embeddings left out)."""
    return {
        "seq": snapshot.seq,
        "stamp": snapshot.stamp,
        "frame": snapshot.frame,
        "nodes": [n.model_dump(mode="json", exclude={"embedding"}) for n in snapshot.nodes],
        "edges": [e.model_dump(mode="json") for e in snapshot.edges],
    }


def _properties(node: GraphNode) -> dict[str, Any]:
    props = node.model_dump(mode="json", exclude={"embedding", "attributes", "position", "lat", "lon"})
    props.update({k: v for k, v in node.attributes.items() if k != FOOTPRINT})
    props["x"], props["y"], props["z"] = node.position.x, node.position.y, node.position.z
    return props


def _geometry(node: GraphNode) -> dict[str, Any] | None:
    ring = node.attributes.get(FOOTPRINT)
    if isinstance(ring, list) and len(ring) >= 8:
        coords = [[ring[i], ring[i + 1]] for i in range(0, len(ring) - 1, 2)]
        if coords[0] != coords[-1]:
            coords.append(coords[0])
        return {"type": "Polygon", "coordinates": [coords]}
    if node.lat is None or node.lon is None:
        return None
    return {"type": "Point", "coordinates": [node.lon, node.lat]}


def to_geojson(snapshot: GraphSnapshot, edges: bool = True) -> dict[str, Any]:
    """A FeatureCollection of the placed nodes (and edges); nodes without a position are left out."""
    features = []
    where: dict[str, list[float]] = {}
    for node in snapshot.nodes:
        geometry = _geometry(node)
        if geometry is None:
            continue
        if node.lat is not None and node.lon is not None:
            where[node.id] = [node.lon, node.lat]
        features.append({"type": "Feature", "id": node.id, "geometry": geometry, "properties": _properties(node)})
    if edges:
        for edge in snapshot.edges:
            if edge.source in where and edge.target in where:
                features.append({
                    "type": "Feature", "id": f"{edge.source}|{edge.target}|{edge.kind}",
                    "geometry": {"type": "LineString", "coordinates": [where[edge.source], where[edge.target]]},
                    "properties": {"kind": edge.kind, "source": edge.source, "target": edge.target, "weight": edge.weight},
                })
    return {"type": "FeatureCollection", "properties": {"seq": snapshot.seq, "stamp": snapshot.stamp}, "features": features}
