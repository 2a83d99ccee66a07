"""A map that is not Helsinki, made on the spot: a town of street blocks as GeoJSON (WGS84),
anywhere on Earth, for trying the whole stack on a second map without a download.

    python -m bench.town --out var/maps/town.geojson [--lat -34.905 --lon -56.19] [--blocks 4] [--seed 0]

The town: `blocks` x `blocks` blocks of `block_m` metres between streets (residential roads the
robot may walk, named in Spanish: "Calle ...", "Avenida ..."), a building in most blocks, named
in Spanish with an English name beside it (`name`, `name:en`) and tagged with what it is
(amenity, tourism, shop), and street furniture along the kerbs (benches, post boxes, bins,
hydrants, bicycle stands). Everything follows from the seed, so a task file made for it
(`python -m services.sim.make_tasks --map FILE`) stays valid. Then:

    causalnav bench --map var/maps/town.geojson --area-m 0 --per-range 4 --variants causalnav
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from shared.geodesy import EnuFrame

# (Spanish name, English name, tags)
BUILDINGS = (
    ("Biblioteca Municipal", "Municipal Library", {"amenity": "library"}),
    ("Escuela Artigas", "Artigas School", {"amenity": "school"}),
    ("Museo de Historia Natural", "Natural History Museum", {"tourism": "museum"}),
    ("Correo Central", "Central Post Office", {"amenity": "post_office"}),
    ("Iglesia de San Marcos", "Saint Mark's Church", {"amenity": "place_of_worship", "building": "church"}),
    ("Mercado del Puerto", "Harbour Market", {"amenity": "marketplace"}),
    ("Teatro Solís", "Solís Theatre", {"amenity": "theatre"}),
    ("Cuartel de Bomberos", "Fire Station", {"amenity": "fire_station"}),
    ("Hospital de Clínicas", "Clinics Hospital", {"amenity": "hospital"}),
    ("Farmacia del Centro", "Centre Pharmacy", {"amenity": "pharmacy"}),
    ("Panadería La Espiga", "La Espiga Bakery", {"shop": "bakery"}),
    ("Intendencia", "Town Hall", {"amenity": "townhall", "building": "civic"}),
    ("Estación Central", "Central Station", {"building": "train_station", "public_transport": "station"}),
    ("Banco República", "Republic Bank", {"amenity": "bank"}),
    ("Café Brasilero", "Brasilero Café", {"amenity": "cafe"}),
    ("Gimnasio Olímpico", "Olympic Gym", {"leisure": "sports_centre"}),
)
STREETS_EAST_WEST = ("Calle Colonia", "Calle Mercedes", "Calle Uruguay", "Calle Paysandú", "Calle Cerro Largo",
                     "Calle Galicia", "Calle Canelones", "Calle Maldonado")
STREETS_NORTH_SOUTH = ("Avenida Rivera", "Calle Ejido", "Calle Yaguarón", "Calle Río Negro", "Calle Convención",
                       "Calle Andes", "Calle Florida", "Calle Soriano")
SIDEWALK_M = 6.0
FURNITURE = ({"amenity": "bench"}, {"amenity": "post_box"}, {"amenity": "waste_basket"},
             {"emergency": "fire_hydrant"}, {"amenity": "bicycle_parking"})


def town(frame: EnuFrame, blocks: int = 4, block_m: float = 80.0, seed: int = 0) -> dict:
    """The town's GeoJSON FeatureCollection, centred on `frame`'s origin."""
    if not 1 <= blocks <= min(len(STREETS_EAST_WEST), len(STREETS_NORTH_SOUTH)) - 1:
        raise ValueError(f"blocks must be 1 to {min(len(STREETS_EAST_WEST), len(STREETS_NORTH_SOUTH)) - 1}")
    rng = np.random.default_rng(seed)
    half = blocks * block_m / 2
    lines = np.linspace(-half, half, blocks + 1)

    def lonlat(*xy: tuple[float, float]) -> list[list[float]]:
        return [[round(float(v), 8) for v in row] for row in frame.lonlat_from_xy(np.array(xy, float))]

    def feature(kind: str, coordinates, fid: str, **props) -> dict:
        return {"type": "Feature", "id": fid, "geometry": {"type": kind, "coordinates": coordinates},
                "properties": props}

    features = []
    # footways beside the north-south streets, 6 m east of their centrelines, from one east-west
    # street to the next: where a walk can start off the road
    walk_x = lines[:-1] + SIDEWALK_M
    # streets: every crossing a shared vertex (and where a footway meets one), so the lines
    # join into one network
    for i, y in enumerate(lines):
        features.append(feature("LineString", lonlat(*((x, y) for x in np.sort(np.r_[lines, walk_x]))),
                                f"way/{100 + i}", highway="residential", name=STREETS_EAST_WEST[i]))
    for j, x in enumerate(lines):
        features.append(feature("LineString", lonlat(*((x, y) for y in lines)), f"way/{200 + j}",
                                highway="residential", name=STREETS_NORTH_SOUTH[j]))
    for j, x in enumerate(walk_x):
        for i in range(blocks):
            y0, y1 = lines[i], lines[i + 1]
            features.append(feature("LineString", lonlat((x, y0), (x, (y0 + y1) / 2), (x, y1)),
                                    f"way/{300 + j * blocks + i}", highway="footway"))
    # a building in most blocks, set back from the kerbs; named ones first, in a shuffled order
    names = [BUILDINGS[k] for k in rng.permutation(len(BUILDINGS))]
    building = 0
    for i in range(blocks):
        for j in range(blocks):
            if rng.random() < 0.15:
                continue  # an open block: a square
            x0, y0 = lines[j] + 12.0, lines[i] + 12.0
            w, d = rng.uniform(25.0, block_m - 24.0), rng.uniform(20.0, block_m - 24.0)
            ring = lonlat((x0, y0), (x0 + w, y0), (x0 + w, y0 + d), (x0, y0 + d), (x0, y0))
            props = {"building": "yes", "building:levels": str(int(rng.integers(1, 5)))}
            if building < len(names):
                spanish, english, tags = names[building]
                props = {**props, **tags, "name": spanish, "name:es": spanish, "name:en": english}
            features.append(feature("Polygon", [ring], f"way/{1000 + building}", **props))
            building += 1
    # street furniture on the kerbs, 3 m off the centrelines
    for k in range(blocks * blocks * 2):
        along, street = rng.uniform(-half + 8.0, half - 8.0), rng.choice(lines)
        side = 3.0 if rng.random() < 0.5 else -3.0
        xy = (along, street + side) if rng.random() < 0.5 else (street + side, along)
        features.append(feature("Point", lonlat(xy)[0], f"node/{5000 + k}", **FURNITURE[k % len(FURNITURE)]))
    return {"type": "FeatureCollection", "features": features}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.town", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="the GeoJSON file to write")
    parser.add_argument("--lat", type=float, default=-34.905, help="the town's centre (default: south of the equator)")
    parser.add_argument("--lon", type=float, default=-56.19, help="(and west of Greenwich)")
    parser.add_argument("--blocks", type=int, default=4, help="blocks along each side (1-7)")
    parser.add_argument("--block-m", type=float, default=80.0, help="metres between streets")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if not (-80 <= args.lat <= 80 and -180 <= args.lon <= 180):
        parser.error("--lat within ±80 and --lon within ±180")
    try:
        data = town(EnuFrame(args.lat, args.lon), args.blocks, args.block_m, args.seed)
    except ValueError as exc:
        parser.error(str(exc))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(data, ensure_ascii=False))
    counts = {kind: sum(f["geometry"]["type"] == kind for f in data["features"]) for kind in ("LineString", "Polygon", "Point")}
    print(f"wrote {args.out}: {counts['LineString']} streets, {counts['Polygon']} buildings, {counts['Point']} objects "
          f"round {args.lat:.4f}, {args.lon:.4f}")
    print(json.dumps({"out": str(args.out), "streets": counts["LineString"], "buildings": counts["Polygon"],
                      "objects": counts["Point"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
