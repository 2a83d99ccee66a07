"""The world from a GeoJSON file (WGS84 lon/lat, RFC 7946).

* `Polygon` / `MultiPolygon` with a `building`, `kind`, `height`, `building:levels` or `name`
  property → a building (an area tagged `landuse`, `natural`, `leisure`, `waterway`,
  `amenity=parking` ... without `building` is not one);
* `LineString` / `MultiLineString` → the walking network (`highway` property; none means a
  footway), and the road network where `highway` is a road a car may use. Lines join where they
  share a vertex (coordinates equal to 1e-7°), as OSM ways join at shared nodes;
* `Point` / `MultiPoint` with OSM-like properties (`amenity=bench`, `emergency=fire_hydrant`,
  ...) or a `category` / `label` property naming a known category → an object.

Properties may be flat (overpass-turbo, osmtogeojson) or under a `tags` object. Feature ids:
the feature's `id`, else its `@id` / `id` property, else `feature/<index>`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon, shape

from shared.geodesy import EnuFrame
from shared.world.labels import Category, category_for_tags, category_for_text
from shared.world.model import (
    WalkNetwork,
    World,
    make_buildings,
    make_map_objects,
    world_bounds,
)
from shared.world.osm import on_ground

_NOT_BUILDING = ("landuse", "natural", "leisure", "waterway", "water", "place", "boundary", "highway")
_BUILDING_KEYS = ("building", "kind", "height", "building:levels", "name")
_NOT_WALKABLE = {"motorway", "motorway_link", "trunk", "trunk_link", "cycleway", "proposed", "construction",
                 "abandoned", "platform", "raceway", "bus_guideway", "escape", "busway"}
_DRIVABLE = {"motorway", "motorway_link", "trunk", "trunk_link", "primary", "primary_link", "secondary",
             "secondary_link", "tertiary", "tertiary_link", "unclassified", "residential", "living_street",
             "service", "road"}
_NOT_PATH = ("railway", "waterway", "barrier", "power", "natural", "boundary", "aerialway")


def _props(feature: dict) -> dict[str, str]:
    raw = dict(feature.get("properties") or {})
    nested = raw.pop("tags", None)
    if isinstance(nested, dict):
        raw = {**nested, **raw}
    return {str(k): str(v) for k, v in raw.items() if v is not None and not isinstance(v, (dict, list))}


def _categorize(tags: dict) -> Category | None:
    cat = category_for_tags(tags)
    if cat is None:
        for key in ("category", "label"):
            if tags.get(key):
                cat = category_for_text(tags[key])
                if cat is not None:
                    break
    return cat


def _features(data) -> list[dict]:
    if isinstance(data, list):
        return data
    if data.get("type") == "FeatureCollection":
        return list(data.get("features") or [])
    if data.get("type") == "Feature":
        return [data]
    raise ValueError("not a GeoJSON FeatureCollection or Feature")


def load_geojson(path: str | Path, origin: EnuFrame | None = None, *, ground_only: bool = True) -> World:
    """The map-derived world of a GeoJSON file (no synthetic objects). `origin`: the ENU frame;
    by default the centre of the bounding box of all its geometry, at h0 = 0."""
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    feats = []
    for i, f in enumerate(_features(data)):
        if not f or not f.get("geometry"):
            continue
        props = _props(f)
        fid = f.get("id") or props.get("@id") or props.get("id") or f"feature/{i}"
        feats.append((str(fid), props, shape(f["geometry"])))
    if not feats:
        raise ValueError(f"{path}: no features with geometry")

    if origin is None:
        b = np.array([g.bounds for _, _, g in feats if not g.is_empty])
        origin = EnuFrame.centred_on(b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max())
    frame = origin

    def to_xy(g):
        return shapely.transform(g, frame.xy_from_lonlat)

    building_items, walk_lines, road_lines, points = [], [], [], []
    node_ids: dict[tuple[float, float], int] = {}

    def ids_of(lonlat: np.ndarray) -> list[int]:
        out = []
        for lon, lat in lonlat:
            key = (round(float(lon), 7), round(float(lat), 7))
            out.append(node_ids.setdefault(key, len(node_ids)))
        return out

    for fid, props, geom in feats:
        kind = geom.geom_type
        if kind in ("Polygon", "MultiPolygon"):
            is_building = "building" in props or (
                any(k in props for k in _BUILDING_KEYS) and not any(k in props for k in _NOT_BUILDING)
                and props.get("amenity") != "parking"
            )
            if is_building and props.get("building") != "no":
                fp = to_xy(geom)
                if isinstance(fp, (Polygon, MultiPolygon)):
                    building_items.append((fid, props, fp))
        elif kind in ("LineString", "MultiLineString"):
            if "highway" not in props and any(k in props for k in _NOT_PATH):
                continue
            if ground_only and not on_ground(props):
                continue
            highway = props.get("highway") or props.get("kind") or "footway"
            attrs = {"kind": highway, "name": props.get("name"), "oneway": props.get("oneway")}
            walkable = highway not in _NOT_WALKABLE and props.get("foot") not in ("no", "private")
            drivable = highway in _DRIVABLE and props.get("motor_vehicle", props.get("access")) not in ("no", "private")
            for line in getattr(geom, "geoms", [geom]):
                lonlat = np.asarray(line.coords, dtype=float)[:, :2]
                if len(lonlat) < 2:
                    continue
                item = (ids_of(lonlat), frame.xy_from_lonlat(lonlat), attrs)
                if walkable:
                    walk_lines.append(item)
                if drivable:
                    road_lines.append(item)
        elif kind in ("Point", "MultiPoint"):
            pts = list(getattr(geom, "geoms", [geom]))
            for j, p in enumerate(pts):
                points.append((fid if len(pts) == 1 else f"{fid}/{j}", props, (p.x, p.y)))

    buildings = make_buildings(building_items, frame)
    walk = WalkNetwork.from_polylines(walk_lines)
    road = WalkNetwork.from_polylines(road_lines)
    items = []
    if points:
        xy = frame.xy_from_lonlat(np.array([p for _, _, p in points], dtype=float))
        items = [(fid, props, (float(x), float(y))) for (fid, props, _), (x, y) in zip(points, xy, strict=True)]
    objects = make_map_objects(items, buildings, walk, categorize=_categorize)
    return World(
        frame=frame, buildings=tuple(buildings), objects=tuple(objects), walk_network=walk,
        road_network=road, bounds=world_bounds(buildings, objects, walk, road), source=str(path),
    )
