"""The world from an OpenStreetMap extract (PBF), read with pyrosm.

* buildings: `get_buildings()` (ways and multipolygon relations), ids `way/<id>`, `relation/<id>`;
* walking network: `get_network("walking", nodes=True)`; road network for vehicles:
  `get_network("driving", nodes=True)`. With `ground_only` (the default) edges that are not on
  the ground plane are left out: tunnels, `layer` < 0, `indoor=yes`, corridors and elevators;
* objects: every node whose tags `labels.OSM_TAGS` maps to a category, ids `node/<id>`.

Nothing is cached on disk; the bundled Helsinki extract loads in about a second.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import shapely

from shared.geodesy import EnuFrame
from shared.world.labels import osm_filter
from shared.world.model import (
    WalkNetwork,
    World,
    make_buildings,
    make_map_objects,
    world_bounds,
)

_META = {"id", "timestamp", "version", "changeset", "visible", "geometry", "osm_type", "tags", "lon", "lat", "u", "v", "length"}
_OFF_GROUND_KINDS = {"corridor", "elevator"}


def _tag_dicts(df) -> list[dict[str, str]]:
    """Each pyrosm row's OSM tags: its tag columns plus its JSON `tags` column (column-wise:
    far faster than `to_dict('records')`)."""
    out: list[dict[str, str]] = [{} for _ in range(len(df))]
    for col in df.columns:
        if col in _META:
            continue
        series = df[col]
        mask = series.notna().to_numpy()
        if not mask.any():
            continue
        values = series.to_numpy(dtype=object)
        for i in np.flatnonzero(mask):
            v = values[i]
            if v != "":
                out[i][col] = str(v)
    if "tags" in df.columns:
        for i, extra in enumerate(df["tags"].to_numpy(dtype=object)):
            if isinstance(extra, str) and len(extra) > 2:
                try:
                    parsed = json.loads(extra)
                except ValueError:
                    continue
                d = out[i]
                for k, v in parsed.items():
                    if k != "members" and v is not None and not (k == "type" and v == "multipolygon"):
                        d.setdefault(k, str(v))
    return out


def on_ground(tags: dict[str, str]) -> bool:
    """False for a way off the ground plane: a tunnel, `layer` < 0, indoors, a corridor, a lift."""
    if tags.get("highway") in _OFF_GROUND_KINDS or tags.get("indoor") == "yes":
        return False
    if tags.get("tunnel") in ("yes", "culvert"):
        return False
    try:
        return float(tags.get("layer", 0)) >= 0
    except ValueError:
        return True


def _network(osm, network_type: str):
    try:
        got = osm.get_network(network_type=network_type, nodes=True)
    except Exception:  # pyrosm raises on extracts without any matching way
        return None
    if got is None or got[1] is None or len(got[1]) == 0:
        return None
    return got[1]


def _to_network(edges, frame: EnuFrame, ground_only: bool) -> WalkNetwork:
    if edges is None:
        return WalkNetwork.from_polylines([])
    geoms = edges.geometry.values
    xy = frame.xy_from_lonlat(shapely.get_coordinates(geoms))
    counts = shapely.get_num_coordinates(geoms)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    us = edges["u"].to_numpy(dtype=np.int64)
    vs = edges["v"].to_numpy(dtype=np.int64)
    lines = []
    for i, tags in enumerate(_tag_dicts(edges)):
        if ground_only and not on_ground(tags):
            continue
        seg = xy[offsets[i]:offsets[i + 1]]
        if len(seg) < 2:
            continue
        ids = [int(us[i]), *([None] * (len(seg) - 2)), int(vs[i])]
        lines.append((ids, seg, {"kind": tags.get("highway", "road"), "name": tags.get("name"), "oneway": tags.get("oneway")}))
    return WalkNetwork.from_polylines(lines)


def load_osm(path: str | Path, origin: EnuFrame | None = None, *, ground_only: bool = True) -> World:
    """The map-derived world of an OSM PBF extract (no synthetic objects).

    `origin`: the ENU frame; by default the centre of the bounding box of everything loaded
    (buildings, network nodes, objects), at h0 = 0."""
    import pyrosm

    osm = pyrosm.OSM(str(path))
    buildings_df = osm.get_buildings()
    walk_df = _network(osm, "walking")
    road_df = _network(osm, "driving")
    pois = osm.get_data_by_custom_criteria(custom_filter=osm_filter(), keep_ways=False, keep_relations=False)

    if origin is None:
        boxes = [df.total_bounds for df in (buildings_df, walk_df, road_df, pois) if df is not None and len(df)]
        if not boxes:
            raise ValueError(f"{path}: no buildings, ways or objects in this extract")
        a = np.array(boxes)
        origin = EnuFrame.centred_on(a[:, 0].min(), a[:, 1].min(), a[:, 2].max(), a[:, 3].max())
    frame = origin

    buildings = []
    if buildings_df is not None and len(buildings_df):
        footprints = shapely.transform(buildings_df.geometry.values, frame.xy_from_lonlat)
        kinds = buildings_df["osm_type"].fillna("way").to_numpy(dtype=object)
        ids = buildings_df["id"].to_numpy(dtype=np.int64)
        buildings = make_buildings(
            ((f"{k}/{i}", t, fp) for k, i, t, fp in zip(kinds, ids, _tag_dicts(buildings_df), footprints, strict=True)),
            frame,
        )

    walk = _to_network(walk_df, frame, ground_only)
    road = _to_network(road_df, frame, ground_only)

    items = []
    if pois is not None and len(pois):
        pxy = frame.xy_from_lonlat(np.column_stack([pois["lon"].to_numpy(float), pois["lat"].to_numpy(float)]))
        ids = pois["id"].to_numpy(dtype=np.int64)
        for i, tags, (x, y) in zip(ids, _tag_dicts(pois), pxy, strict=True):
            items.append((f"node/{i}", tags, (float(x), float(y))))
    objects = make_map_objects(items, buildings, walk)

    return World(
        frame=frame, buildings=tuple(buildings), objects=tuple(objects), walk_network=walk,
        road_network=road, bounds=world_bounds(buildings, objects, walk, road), source=str(path),
    )
