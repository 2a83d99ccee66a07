import json
import math

import pytest

from bench.spl_free_space import main, rescored
from services.sim.tasks import dump_tasks, parse_tasks
from tests.campus import CAMPUS, campus_file  # noqa: F401  (fixture)


def result(task_id, success, path_length_m, shortest_path_m, range_="small"):
    spl = shortest_path_m / max(path_length_m, shortest_path_m) if success else 0.0
    return {"task_id": task_id, "range": range_, "success": success, "spl": spl, "path_length_m": path_length_m,
            "shortest_path_m": shortest_path_m, "collisions": 0}


def test_spl_on_the_free_way_takes_the_shorter_and_a_miss_stays_zero():
    results = [result("a", True, 70.0, 85.0), result("b", False, 30.0, 85.0), result("c", True, 40.0, 38.0),
               result("d", True, 40.0, 38.0), result("museum", True, 60.0, 140.0)]
    again = rescored(results, {"a": (85.0, 62.0), "b": (85.0, 62.0), "c": (38.0, None), "d": (38.0, 45.0),
                               "museum": (50.0, 44.0)})
    assert [r["spl_free"] for r in again] == [pytest.approx(62.0 / 70.0), 0.0, pytest.approx(38.0 / 40.0),
                                              pytest.approx(38.0 / 40.0), pytest.approx(44.0 / 60.0)]
    assert [r["spl"] for r in again[:4]] == [r["spl"] for r in results[:4]]  # SPL on the walking path as it was
    assert again[0]["free_path_m"] == 62.0 and again[2]["free_path_m"] is None
    # a building whose nearest side is a 50 m walk, recorded as the 140 m way to one door
    assert again[4]["shortest_path_m"] == 50.0 and again[4]["spl"] == pytest.approx(50.0 / 60.0)
    assert results[4]["spl"] == 1.0


def test_a_run_on_the_campus_is_scored_again_from_its_files(tmp_path, campus_file, capsys):  # noqa: F811
    (slat, slon, _), (tlat, tlon, _) = CAMPUS.to_wgs84(0.0, -20.0, 0.0), CAMPUS.to_wgs84(35.0, 25.0, 0.0)
    tasks = parse_tasks([{"id": "lawn", "instruction": "go to the lawn", "range": "small",
                          "start": {"lat": float(slat), "lon": float(slon), "yaw": 0.0},
                          "target": {"lat": float(tlat), "lon": float(tlon)}}])
    tasks_file = dump_tasks(tasks, tmp_path / "tasks.json")
    episodes = tmp_path / "episodes.json"
    episodes.write_text(json.dumps({"results": [result("lawn", True, 70.0, 85.0)]}))
    assert main(["--tasks", str(tasks_file), "--episodes", str(episodes), "--map", str(campus_file)]) == 0
    out = capsys.readouterr().out
    figures = json.loads(out.strip().splitlines()[-1])
    corner = math.dist((0, -20), (30.35, -0.35)) + math.dist((30.35, -0.35), (35, 25))
    assert figures["SPL"] == {"small": 100.0} and figures["shorter"] == 1 and figures["episodes"] == 1
    assert 100 * corner / 70 * 0.97 < figures["SPL_free"]["small"] < 100 * corner / 70 * 1.01
    assert "lawn: free way " in out and figures["buildings_shorter"] == 0


def test_a_building_task_recorded_with_the_way_to_one_door_is_scored_by_its_nearest_side(tmp_path, campus_file, capsys):  # noqa: F811
    from shared.world import load_world

    world = load_world(campus_file, seed=0, origin=(CAMPUS.lat0, CAMPUS.lon0))
    library = world.building("Library")
    minx, miny, maxx, maxy = library.footprint.bounds
    (slat, slon, _), (tlat, tlon, _) = CAMPUS.to_wgs84(-60.0, -20.0, 0.0), CAMPUS.to_wgs84(maxx + 30.0, miny, 0.0)
    tasks = parse_tasks([{"id": "library", "instruction": "go to the library", "range": "large",
                          "start": {"lat": float(slat), "lon": float(slon), "yaw": 0.0},
                          "target": {"lat": float(tlat), "lon": float(tlon), "id": library.id, "kind": "building"},
                          "shortest_path_m": 200.0}])
    tasks_file = dump_tasks(tasks, tmp_path / "tasks.json")
    episodes = tmp_path / "episodes.json"
    episodes.write_text(json.dumps({"results": [result("library", True, 150.0, 200.0, "large")]}))
    assert main(["--tasks", str(tasks_file), "--episodes", str(episodes), "--map", str(campus_file)]) == 0
    out = capsys.readouterr().out
    figures = json.loads(out.strip().splitlines()[-1])
    walk = world.walk_network.largest_component()
    start = walk.snap(*world.frame.xy_from_lonlat([[slon, slat]])[0])[0]
    nearest_side = walk.path_length_to_area(start, library.footprint)
    assert figures["SPL_recorded"] == {"large": 100.0} and figures["buildings_shorter"] == 1
    assert figures["SPL"]["large"] == pytest.approx(100 * nearest_side / 150.0, abs=0.1) and nearest_side < 150.0
    assert "library: walk to the building's nearest side" in out


def test_missing_files_are_refused(tmp_path):
    with pytest.raises(SystemExit):
        main(["--tasks", str(tmp_path / "none.json"), "--episodes", str(tmp_path / "none.json")])
