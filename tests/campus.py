"""A small campus made in the test: three buildings, a walking loop, a road, a few objects."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from shared.geodesy import EnuFrame

CAMPUS = EnuFrame(60.2050, 24.9610)
# path vertices in ENU metres: A–B–C is 150 m along the axes; A–E–C is the 152.6 m diagonal
A, B, C, D, E = (-60.0, -20.0), (40.0, -20.0), (40.0, 30.0), (40.0, -50.0), (-10.0, 60.0)


def lonlat(*xy):
    return [[float(v) for v in row] for row in CAMPUS.lonlat_from_xy(np.array(xy))]


def _rect(x0, y0, x1, y1):
    return [lonlat((x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0))]


def _feature(geometry_type, coordinates, **props):
    return {"type": "Feature", "geometry": {"type": geometry_type, "coordinates": coordinates}, "properties": props}


def write_campus(directory) -> Path:
    """The campus as a GeoJSON file in `directory`."""
    features = [
        _feature("Polygon", _rect(-50, -10, -20, 20), name="Main Hall", building="university", height="12 m",
                 **{"name:fi": "Päätalo"}),
        _feature("Polygon", _rect(0, 0, 30, 15), name="Library", building="yes", amenity="library",
                 **{"building:levels": "3"}),
        _feature("MultiPolygon", [_rect(50, -40, 70, -30), _rect(50, -25, 70, -15)], name="Labs", building="yes"),
        _feature("Polygon", _rect(-60, -60, -40, -40), landuse="grass"),  # not a building
        _feature("LineString", lonlat(A, B, C), highway="footway", name="Campus walk"),
        _feature("LineString", lonlat(B, D), highway="residential"),
        _feature("LineString", lonlat(A, E, C), highway="path"),
        _feature("LineString", lonlat((200, 0), (210, 0)), highway="footway"),  # isolated
        _feature("Point", lonlat((-5, -23))[0], amenity="bench"),
        _feature("Point", lonlat((42, 0))[0], amenity="post_box"),
        _feature("Point", lonlat((38, 10))[0], amenity="waste_basket"),
        _feature("Point", lonlat((43, -40))[0], emergency="fire_hydrant"),
        _feature("Point", lonlat((10, -17))[0], category="traffic cone"),
        _feature("Point", lonlat((12, 5))[0], amenity="vending_machine"),  # inside the library
        _feature("Point", lonlat((0, 35))[0], amenity="restaurant"),  # not an object
    ]
    path = Path(directory) / "campus.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    return path


@pytest.fixture
def campus_file(tmp_path):
    return write_campus(tmp_path)


