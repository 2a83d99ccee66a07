"""The demo's goal on another map: a named building a walk away from where the robot starts."""

from __future__ import annotations

import pytest

from shared.demo import goal_on
from tests.town import FAR_TOWN, write_town


def test_on_another_map_the_demo_goes_to_the_named_building_nearest_the_walk_it_asks_for(tmp_path):
    town = write_town(tmp_path, FAR_TOWN, "far-town.geojson")
    # the robot starts at the corner of Main Street and Fifth Avenue: the Art Museum's, the Town
    # Hall's and the Library's nearest sides are some 47 m away, the Harbour Office's 214 m;
    # a building is named in English where the map has its English name
    assert goal_on(town, walk_m=50.0) in ("take me to Art Museum", "take me to Town Hall", "take me to Library")
    assert goal_on(town, walk_m=250.0) == "take me to Harbour Office"


def test_a_map_without_named_buildings_asks_for_a_goal(tmp_path):
    bare = tmp_path / "bare.geojson"
    bare.write_text('{"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {"highway": '
                    '"footway"}, "geometry": {"type": "LineString", "coordinates": [[-56.19, -34.9], [-56.189, -34.9]]}}]}')
    with pytest.raises(ValueError, match="--goal"):
        goal_on(bare)
