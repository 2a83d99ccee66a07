"""`python -m bench.town`: a second map anywhere on Earth, whole enough to run tasks on."""

from __future__ import annotations

import json

from bench.town import main
from services.sim.make_tasks import candidates_from_world
from shared.world import load_world


def test_the_town_is_one_walkable_network_of_named_buildings_where_tasks_can_be_made(tmp_path, capsys):
    out = tmp_path / "town.geojson"
    assert main(["--out", str(out), "--lat", "-33.45", "--lon", "-70.66", "--blocks", "3", "--seed", "2"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["out"] == str(out)
    world = load_world(out, synthetic_density=0)
    assert world.frame.lat0 < 0 and world.frame.lon0 < 0  # where it was asked for, not Helsinki
    walk = world.walk_network
    assert len(walk.largest_component()) == len(walk)  # every street, crossing and footway joined
    named = [b for b in world.buildings if b.name]
    assert len(named) >= 5 and all(b.names.get("name:en") for b in named)
    assert not any(o.indoor for o in world.objects) and len(world.objects) >= 9
    candidates = candidates_from_world(world)
    assert candidates.starts and len(candidates.targets) >= len(named)
    # the seed decides the town
    again = tmp_path / "again.geojson"
    main(["--out", str(again), "--lat", "-33.45", "--lon", "-70.66", "--blocks", "3", "--seed", "2"])
    assert again.read_bytes() == out.read_bytes()


def test_a_town_too_big_or_off_the_globe_is_refused(tmp_path, capsys):
    import pytest

    for argv in (["--blocks", "9"], ["--lat", "95"]):
        with pytest.raises(SystemExit) as exited:
            main(["--out", str(tmp_path / "x.geojson"), *argv])
        assert exited.value.code == 2
    assert "blocks must be" in capsys.readouterr().err
