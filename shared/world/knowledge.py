"""What the offline map knows besides buildings and paths: named streets, the corners where
they meet, named places (shops, cafés, museums, stations, transit stops) and the transit
routes that serve the stops. The graph service turns it into nodes; retrieval resolves
"the corner of Main Street and Fifth Avenue" or "the stop for the 4 to the harbour" with it.

    knowledge = load_knowledge(map_file, frame)      # OSM PBF or GeoJSON
    knowledge = build_knowledge(ways, points, routes)  # the pure core, from records

* **Streets**: every way with a `highway` tag and a name, grouped by name (a street is all the
  ways that carry its name: a city street is split into dozens of OSM ways). Id
  `street/<name>`; geometry a MultiLineString in the map frame.
* **Intersections**: where two differently named streets share a vertex (an OSM node; in
  GeoJSON, equal coordinates). The vertices of one pair of streets within
  `corner_merge_m` are one corner (a dual carriageway crosses a street twice, a roundabout
  many times). Id `intersection/<a>+<b>` (`#2`, `#3` ... for the same pair far apart).
* **Places**: named map points whose tags say what they are (`PLACE_KINDS`); transit stops
  (`highway=bus_stop`, `railway=tram_stop`, `public_transport=platform` ...) whether named or
  not; a stop position joins the platform of its name within `stop_merge_m` (OSM draws both
  for one stop), while two platforms stay two stops (one each way). Id `place/<osm id>`.
* **Routes**: OSM route relations (`route=bus|tram|subway|train|light_rail|ferry`) with their
  line number (`ref`), name, `from`, `to` and stop members; a stop also takes the lines of
  its `route_ref` tag, without a direction.

Every name a thing has (`name`, `name:en`, `name:fi`, `name:sv`, `alt_name`, `old_name`,
`official_name`, `short_name` ...) is kept, and a stop's code (`ref`, as its sign shows it);
`label` is the English one where there is one.
Pure but for `load_knowledge`; coordinates are map-frame metres.
"""

from __future__ import annotations

import json
import math
import re
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString, MultiLineString, Point

from shared.geodesy import EnuFrame
from shared.world.model import names_from_tags

XY = tuple[float, float]

# what a named map point is, by its tags: the first (key, value) that matches, value "*" for any
PLACE_KINDS: tuple[tuple[str, str, str], ...] = (
    ("railway", "station", "station"), ("railway", "halt", "station"), ("railway", "tram_stop", "tram stop"),
    ("railway", "subway_entrance", "metro entrance"), ("public_transport", "station", "station"),
    ("highway", "bus_stop", "bus stop"), ("amenity", "bus_station", "bus station"),
    ("amenity", "ferry_terminal", "ferry terminal"), ("public_transport", "platform", "stop"),
    ("public_transport", "stop_position", "stop"),
    ("amenity", "cafe", "cafe"), ("amenity", "restaurant", "restaurant"), ("amenity", "fast_food", "fast food"),
    ("amenity", "bar", "bar"), ("amenity", "pub", "pub"), ("amenity", "ice_cream", "ice cream shop"),
    ("amenity", "library", "library"), ("amenity", "pharmacy", "pharmacy"), ("amenity", "bank", "bank"),
    ("amenity", "post_office", "post office"), ("amenity", "cinema", "cinema"), ("amenity", "theatre", "theatre"),
    ("amenity", "townhall", "town hall"), ("amenity", "university", "university"), ("amenity", "college", "college"),
    ("amenity", "school", "school"), ("amenity", "hospital", "hospital"), ("amenity", "clinic", "clinic"),
    ("amenity", "dentist", "dentist"), ("amenity", "doctors", "doctor"), ("amenity", "police", "police station"),
    ("amenity", "fuel", "fuel station"), ("amenity", "marketplace", "market"),
    ("amenity", "place_of_worship", "church"), ("amenity", "arts_centre", "arts centre"),
    ("amenity", "community_centre", "community centre"), ("amenity", "nightclub", "nightclub"),
    ("amenity", "embassy", "embassy"), ("amenity", "courthouse", "courthouse"),
    ("tourism", "museum", "museum"), ("tourism", "gallery", "art gallery"), ("tourism", "hotel", "hotel"),
    ("tourism", "hostel", "hostel"), ("tourism", "guest_house", "guest house"), ("tourism", "attraction", "attraction"),
    ("tourism", "information", "tourist information"), ("tourism", "viewpoint", "viewpoint"),
    ("shop", "supermarket", "supermarket"), ("shop", "convenience", "convenience store"),
    ("shop", "bakery", "bakery"), ("shop", "books", "bookshop"), ("shop", "clothes", "clothes shop"),
    ("shop", "*", "shop"), ("leisure", "park", "park"),
    ("historic", "*", "historic site"),
)
STOP_KINDS = {"tram stop", "bus stop", "stop", "station", "bus station", "ferry terminal", "metro entrance"}
TRANSIT_MODES = ("bus", "tram", "subway", "train", "light_rail", "ferry", "trolleybus", "monorail")
# ways that are not streets a person names: platforms, corridors, lifts
_NOT_STREET = {"platform", "corridor", "elevator", "proposed", "construction", "abandoned", "raceway"}


def place_kind(tags: dict) -> str | None:
    """What a map point is, in words ("cafe", "tram stop"), or None for nothing a place."""
    for key, value, kind in PLACE_KINDS:
        got = tags.get(key)
        if got is not None and (value == "*" or got == value) and got not in ("no", "disused"):
            return f"{got.replace('_', ' ')} shop" if key == "shop" and value == "*" and got != "yes" else kind
    return None


def label_of(names: dict[str, str]) -> str | None:
    """The name shown: the English one where the map has it."""
    return names.get("name:en") or names.get("name") or next(iter(names.values()), None)


def slug(text: str) -> str:
    return re.sub(r"\s+", "_", text.strip().casefold())


@dataclass(frozen=True)
class Street:
    id: str
    label: str
    names: dict[str, str]
    kinds: tuple[str, ...]  # the highway values of its ways
    geometry: MultiLineString  # map frame

    def distance_to(self, x: float, y: float) -> float:
        return float(self.geometry.distance(Point(x, y)))


@dataclass(frozen=True)
class Intersection:
    id: str
    label: str  # "Aleksanterinkatu & Mikonkatu"
    streets: tuple[str, str]  # street ids
    xy: XY


@dataclass(frozen=True)
class TransitRoute:
    id: str
    mode: str  # bus, tram, ...
    ref: str  # the line number people say: "4", "550"
    name: str = ""
    origin: str = ""  # OSM `from`
    destination: str = ""  # OSM `to`
    via: str = ""

    def words(self) -> str:
        """The route as a rider says it: "tram 4 to Katajanokka"."""
        out = f"{self.mode.replace('_', ' ')} {self.ref}".strip()
        return f"{out} to {self.destination}" if self.destination else out


@dataclass(frozen=True)
class Place:
    id: str
    label: str
    kind: str  # "cafe", "tram stop", ...
    names: dict[str, str]
    xy: XY
    routes: tuple[TransitRoute, ...] = ()
    osm_ids: tuple[str, ...] = ()  # every map point merged into it

    @property
    def is_stop(self) -> bool:
        return self.kind in STOP_KINDS


@dataclass
class MapKnowledge:
    streets: list[Street] = field(default_factory=list)
    intersections: list[Intersection] = field(default_factory=list)
    places: list[Place] = field(default_factory=list)
    routes: list[TransitRoute] = field(default_factory=list)

    def counts(self) -> dict[str, int]:
        return {"streets": len(self.streets), "intersections": len(self.intersections), "places": len(self.places),
                "stops": sum(p.is_stop for p in self.places), "routes": len(self.routes)}


@dataclass(frozen=True)
class WayRecord:
    """A line of the map: its tags and vertices, each vertex with the map's id for it where
    it has one (an OSM node id; None between the ends of a pyrosm edge)."""
    tags: dict[str, str]
    xy: np.ndarray  # (n, 2) map frame
    vertex_ids: Sequence[object | None]


@dataclass(frozen=True)
class PointRecord:
    id: str  # "node/123"
    tags: dict[str, str]
    xy: XY


@dataclass(frozen=True)
class RouteRecord:
    id: str  # "relation/123"
    tags: dict[str, str]
    stop_ids: tuple[str, ...]  # member nodes, "node/123"


def build_knowledge(ways: Iterable[WayRecord], points: Iterable[PointRecord], routes: Iterable[RouteRecord] = (),
                    corner_merge_m: float = 30.0, stop_merge_m: float = 40.0) -> MapKnowledge:
    """Streets, corners, places and routes from the map's records (see the module's doc)."""
    streets, vertex_streets = _streets(ways)
    by_id = {s.id: s for s in streets}
    intersections = _intersections(vertex_streets, by_id, corner_merge_m)
    transit = [r for r in routes if r.tags.get("route") in TRANSIT_MODES]
    route_list = [_route(r) for r in transit]
    served: dict[str, list[TransitRoute]] = defaultdict(list)
    for record, route in zip(transit, route_list, strict=True):
        for stop in record.stop_ids:
            served[stop].append(route)
    places = _places(points, served, stop_merge_m)
    return MapKnowledge(streets=streets, intersections=intersections, places=places, routes=route_list)


def _streets(ways: Iterable[WayRecord]) -> tuple[list[Street], dict[object, tuple[XY, set[str]]]]:
    parts: dict[str, list[np.ndarray]] = defaultdict(list)
    names: dict[str, dict[str, str]] = defaultdict(dict)
    kinds: dict[str, set[str]] = defaultdict(set)
    vertex_streets: dict[object, tuple[XY, set[str]]] = {}
    for way in ways:
        kind = way.tags.get("highway")
        way_names = names_from_tags(way.tags)
        if kind is None or kind in _NOT_STREET or "name" not in way_names or len(way.xy) < 2:
            continue
        street_id = f"street/{slug(way_names['name'])}"
        parts[street_id].append(np.asarray(way.xy, float))
        for key, value in way_names.items():
            names[street_id].setdefault(key, value)
        kinds[street_id].add(kind)
        for vid, (x, y) in zip(way.vertex_ids, way.xy, strict=True):
            if vid is not None:
                vertex_streets.setdefault(vid, ((float(x), float(y)), set()))[1].add(street_id)
    streets = [Street(sid, label_of(names[sid]) or sid, dict(names[sid]), tuple(sorted(kinds[sid])),
                      MultiLineString([LineString(p) for p in parts[sid]])) for sid in sorted(parts)]
    return streets, vertex_streets


def _intersections(vertex_streets: dict[object, tuple[XY, set[str]]], streets: dict[str, Street],
                   merge_m: float) -> list[Intersection]:
    """Corners: a vertex shared by two streets; one pair's vertices within `merge_m` are one."""
    spots: dict[tuple[str, str], list[XY]] = defaultdict(list)
    for xy, ids in vertex_streets.values():
        for a in ids:
            for b in ids:
                if a < b:
                    spots[(a, b)].append(xy)
    out = []
    for (a, b), points in sorted(spots.items()):
        for n, group in enumerate(_merge(points, merge_m), start=1):
            x, y = np.mean(group, axis=0)
            suffix = "" if n == 1 else f"#{n}"
            out.append(Intersection(f"intersection/{a.split('/', 1)[1]}+{b.split('/', 1)[1]}{suffix}",
                                    f"{streets[a].label} & {streets[b].label}", (a, b), (float(x), float(y))))
    return out


def _merge(points: list[XY], radius_m: float) -> list[list[XY]]:
    """Greedy single-link groups of points within `radius_m` of a group's first point."""
    groups: list[list[XY]] = []
    for p in sorted(points):
        for g in groups:
            if math.dist(g[0], p) <= radius_m:
                g.append(p)
                break
        else:
            groups.append([p])
    return groups


def _route(record: RouteRecord) -> TransitRoute:
    t = record.tags
    return TransitRoute(id=f"route/{record.id.split('/', 1)[-1]}", mode=t.get("route", ""), ref=t.get("ref", ""),
                        name=t.get("name", ""), origin=t.get("from", ""), destination=t.get("to", ""),
                        via=t.get("via", ""))


def _places(points: Iterable[PointRecord], served: dict[str, list[TransitRoute]], stop_merge_m: float) -> list[Place]:
    places: list[Place] = []
    stops: dict[str, list[int]] = defaultdict(list)  # stop name → indices in `places`
    for p in points:
        kind = place_kind(p.tags)
        names = names_from_tags(p.tags)
        if kind is None or (not names and kind not in STOP_KINDS):
            continue
        if kind in STOP_KINDS and (ref := str(p.tags.get("ref") or "").strip()) and len(ref) >= 3:
            names["ref"] = ref  # the stop's code, as its sign shows it ("bus stop 2047", "H2053")
        routes = list(served.get(p.id, ()))
        for ref in (p.tags.get("route_ref") or "").replace(",", ";").split(";"):
            if ref.strip() and not any(r.ref == ref.strip() for r in routes):
                routes.append(TransitRoute(id=f"route_ref/{ref.strip()}", mode="", ref=ref.strip()))
        label = label_of(names) or kind
        if kind in STOP_KINDS and names:
            # OSM draws a stop as a platform (where one waits) and a stop position (on the
            # road): the position joins the platform of its name. Two platforms are two stops
            # (one each way, often on either side of the street), never merged.
            same = [i for i in stops[label.casefold()] if math.dist(places[i].xy, p.xy) <= stop_merge_m
                    and "stop" in (kind, places[i].kind)]
            if same:
                i = same[0]
                old = places[i]
                merged = list(old.routes) + [r for r in routes if r not in old.routes]
                # the stop keeps the place of its first point; a station outranks a platform
                kind = old.kind if old.kind != "stop" else kind
                places[i] = Place(old.id, old.label, kind, {**names, **old.names}, old.xy, tuple(merged),
                                  (*old.osm_ids, p.id))
                continue
            stops[label.casefold()].append(len(places))
        places.append(Place(f"place/{p.id}", label, kind, names, p.xy, tuple(routes), (p.id,)))
    return places


# --- reading maps ---------------------------------------------------------------------------
def load_knowledge(path: str | Path | None, frame: EnuFrame, **kwargs) -> MapKnowledge:
    """The map's knowledge (the default map: the bundled central Helsinki), in `frame`."""
    from shared.world.load import default_map_path

    path = Path(path) if path is not None else default_map_path()
    if path.suffix.lower() in (".geojson", ".json"):
        return build_knowledge(*_geojson_records(path, frame), **kwargs)
    return build_knowledge(*_osm_records(path, frame), **kwargs)


def _osm_records(path: Path, frame: EnuFrame) -> tuple[list[WayRecord], list[PointRecord], list[RouteRecord]]:
    import pyrosm

    from shared.world.osm import _tag_dicts

    osm = pyrosm.OSM(str(path))
    ways: list[WayRecord] = []
    try:
        got = osm.get_network(network_type="all", nodes=True)
    except Exception:  # pyrosm raises on extracts without any matching way
        got = None
    if got is not None and got[1] is not None and len(got[1]):
        edges = got[1]
        geoms = edges.geometry.values
        xy = frame.xy_from_lonlat(shapely.get_coordinates(geoms))
        offsets = np.concatenate([[0], np.cumsum(shapely.get_num_coordinates(geoms))])
        us, vs = edges["u"].to_numpy(np.int64), edges["v"].to_numpy(np.int64)
        for i, tags in enumerate(_tag_dicts(edges)):
            if "name" not in tags:
                continue
            seg = xy[offsets[i]:offsets[i + 1]]
            ways.append(WayRecord(tags, seg, [int(us[i]), *([None] * (len(seg) - 2)), int(vs[i])]))
    points: list[PointRecord] = []
    wanted = {key: True for key, _, _ in PLACE_KINDS}
    pois = osm.get_pois(custom_filter=wanted)
    if pois is not None and len(pois):
        pois = pois[pois["osm_type"] == "node"]
        pxy = frame.xy_from_lonlat(np.column_stack([pois["lon"].to_numpy(float), pois["lat"].to_numpy(float)]))
        for oid, tags, (x, y) in zip(pois["id"].to_numpy(np.int64), _tag_dicts(pois), pxy, strict=True):
            points.append(PointRecord(f"node/{oid}", tags, (float(x), float(y))))
    routes: list[RouteRecord] = []
    rel = osm.get_data_by_custom_criteria(custom_filter={"route": list(TRANSIT_MODES)}, keep_nodes=False,
                                          keep_ways=False, keep_relations=True)
    if rel is not None and len(rel):
        for rid, tags, raw in zip(rel["id"].to_numpy(np.int64), _tag_dicts(rel), rel["tags"].to_numpy(object),
                                  strict=True):
            members = []
            if isinstance(raw, str):
                try:
                    members = json.loads(raw).get("members") or []
                except ValueError:
                    members = []
            stops = tuple(f"node/{m['member_id']}" for m in members
                          if m.get("member_type") == "node" and str(m.get("member_role", "")).startswith(("stop", "platform")))
            routes.append(RouteRecord(f"relation/{rid}", tags, stops))
    return ways, points, routes


def _geojson_records(path: Path, frame: EnuFrame) -> tuple[list[WayRecord], list[PointRecord], list[RouteRecord]]:
    """Lines with `highway` are ways (a vertex is known by its coordinates), points are
    places; a feature with `type=route` (any geometry) and a `stops` list of feature ids is a
    route."""
    from shared.world.geojson import _features, _props

    data = json.loads(Path(path).read_text(encoding="utf-8"))
    ways, points, routes = [], [], []
    for index, feature in enumerate(_features(data)):
        geometry, props = feature.get("geometry") or {}, _props(feature) if feature else {}
        fid = str(feature.get("id") or props.get("@id") or props.get("id") or f"feature/{index}")
        kind = geometry.get("type")
        if props.get("type") == "route":
            stops = (feature.get("properties") or {}).get("stops") or []
            if isinstance(stops, str):
                stops = [s for s in stops.split(";") if s]
            routes.append(RouteRecord(fid, {k: str(v) for k, v in props.items() if k != "stops"},
                                      tuple(str(s) for s in stops)))
        elif kind in ("LineString", "MultiLineString") and "highway" in props:
            lines = [geometry["coordinates"]] if kind == "LineString" else geometry["coordinates"]
            for line in lines:
                lonlat = np.asarray(line, float)[:, :2]
                ids = [(round(lon, 7), round(lat, 7)) for lon, lat in lonlat]
                ways.append(WayRecord({k: str(v) for k, v in props.items()}, frame.xy_from_lonlat(lonlat), ids))
        elif kind == "Point":
            lon, lat = geometry["coordinates"][:2]
            (x, y), = frame.xy_from_lonlat(np.array([[lon, lat]], float))
            points.append(PointRecord(fid, {k: str(v) for k, v in props.items()},
                                      (float(x), float(y))))
    return ways, points, routes
