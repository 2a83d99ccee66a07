"""The end-to-end benchmark's own parts: tables from scores, the cache key, the store copy, its
options. (Its runs through the stack are the slow test in tests/integration/test_bench.py.)"""

from __future__ import annotations

import csv
import json
import sqlite3

import pytest

from bench.navigation import (
    VARIANTS,
    Session,
    cache_key,
    copy_store,
    count_cpu,
    cpu_per_sim_s,
    draw_episodes,
    earlier_run,
    joined,
    latency_samples,
    latency_table,
    main,
    plot_latencies,
    read_run,
    summarise,
    wall_limit,
    write_run,
    write_summary,
    write_tables,
)
from services.sim.tasks import parse_tasks
from shared.messages import EpisodeResult, Health
from tests.campus import campus_file  # noqa: F401  (fixture)


def result(range_: str, success: bool, spl: float, collisions: int = 0, length: float = 50.0) -> dict:
    return {"range": range_, "success": success, "spl": spl, "collisions": collisions, "path_length_m": length}


def test_the_table_is_per_range_with_sr_and_spl_in_percent():
    table = summarise([result("small", True, 0.9), result("small", False, 0.0, collisions=2, length=10.0),
                       result("large", True, 0.8, length=150.0)])
    assert list(table) == ["small", "large"]  # no medium episodes: no medium row
    assert table["small"] == {"SR": 50.0, "SPL": 45.0, "CC": 1.0, "TL": 30.0, "episodes": 2}
    assert table["large"]["SR"] == 100.0 and table["large"]["TL"] == 150.0


def test_latencies_pool_every_session():
    a, b = Session(solve_ms=[1.0, 2.0, 3.0]), Session(solve_ms=[4.0])
    a.health = {"sim": [{"loop_ms": 30.0}, {"loop_ms": 50.0}], "planner": [{"cycle_ms": 40.0}, {"reason": "x"}]}
    table = latency_table([a, b])
    assert table["control_solve"]["samples"] == 4 and table["control_solve"]["p50"] == 2.5
    assert table["loop_sensor_to_command"]["samples"] == 2
    assert table["planner_cycle"] == {"p50": 40.0, "p95": 40.0, "samples": 1}
    assert table["perception_sweep"] == {"p50": None, "p95": None, "samples": 0}


def test_tables_are_written_as_markdown_csv_and_png(tmp_path):
    summary = {"table1": {"causalnav": summarise([result("small", True, 0.9)]),
                          "flat": summarise([result("small", False, 0.0)])},
               "table3": {}, "table4": latency_table([Session(solve_ms=[1.0, 2.0])])}
    written = write_tables(summary, tmp_path)
    names = sorted(p.name for p in written)
    assert names == ["table1.csv", "table1.md", "table1.png", "table4.csv", "table4.md", "table4.png"]
    rows = list(csv.reader((tmp_path / "table1.csv").open()))
    assert rows[0][:4] == ["variant", "range", "SR %", "SPL %"]
    assert rows[1][:3] == ["CausalNav", "small", "100.0"] and rows[2][:3] == ["flat retrieval", "small", "0.0"]
    assert "| CausalNav | small | 100.0 |" in (tmp_path / "table1.md").read_text()
    assert (tmp_path / "table1.png").stat().st_size > 1000


def test_the_cache_key_follows_the_tasks_the_seed_and_the_graph_settings(tmp_path):
    tasks = tmp_path / "tasks.json"
    tasks.write_text("[]")
    key = cache_key(None, tasks, 0, {})
    assert key == cache_key(None, tasks, 0, {})
    assert key != cache_key(None, tasks, 1, {})
    assert key != cache_key(None, tasks, 0, {"CAUSALNAV_GRAPH__CORE__DYNAMIC_FILTER": "velocity"})
    tasks.write_text('[{"id": "x"}]')
    assert key != cache_key(None, tasks, 0, {})


def test_the_store_is_copied_whole_with_its_journal(tmp_path):
    source = tmp_path / "graph.sqlite"
    db = sqlite3.connect(source)
    db.execute("PRAGMA journal_mode=WAL")
    db.execute("CREATE TABLE nodes (id TEXT, kind TEXT)")
    db.execute("INSERT INTO nodes VALUES ('b1', 'building')")
    db.commit()  # in the WAL, not yet in the main file: an open writer, as the graph service is
    copy_store(source, tmp_path / "cache" / "copy.sqlite")
    db.close()
    with sqlite3.connect(tmp_path / "cache" / "copy.sqlite") as copy:
        assert copy.execute("SELECT id, kind FROM nodes").fetchall() == [("b1", "building")]


def test_the_wall_limit_grows_with_the_tasks():
    short = parse_tasks([{"id": "a", "instruction": "go", "target": {"lat": 60.17, "lon": 24.94},
                          "start": {"lat": 60.17, "lon": 24.941}, "range": "small", "shortest_path_m": 40.0}])
    assert wall_limit(short) < wall_limit(short * 3)


def test_bad_options_are_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--variants", "causalnav,teleport", "--out", str(tmp_path)])
    assert exit_.value.code == 2 and "teleport" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--tasks", str(tmp_path / "missing.json"), "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        main(["--pace", "0", "--out", str(tmp_path)])
    assert not (tmp_path / "summary.json").exists()


def test_every_scored_episode_gets_a_picture(tmp_path, campus_file):  # noqa: F811
    from shared.messages import EpisodeResult
    from shared.world import load_world

    world = load_world(campus_file, synthetic_density=0)
    lat, lon, _ = world.frame.to_wgs84(-20.0, -20.0, 0.0)
    session = Session(
        results=[EpisodeResult(stamp=50.0, index=0, task_id="small-001", range="small", instruction="the bench",
                               success=False, spl=0.0, path_length_m=20.0, shortest_path_m=40.0, collisions=1,
                               time_s=50.0, final_distance_m=20.0, trail=[(-60.0, -20.0), (-40.0, -20.0)],
                               contacts_at=[(-45.0, -20.0)], target_xy=(-5.0, -23.0))],
        goals=[{"index": 0, "task_id": "small-001", "resolved": "bench", "target": [float(lat), float(lon)],
                "planner": {"state": "failed", "reason": "blocked", "remaining_m": 20.0}}])
    (picture,) = draw_episodes(session, tmp_path / "no-store.sqlite", campus_file, tmp_path / "episodes")
    assert picture.name == "000-small-001.png" and picture.stat().st_size > 10_000
    assert draw_episodes(Session(), tmp_path / "x.sqlite", campus_file, tmp_path / "none") == []


def test_the_ablation_and_the_latency_distributions_are_plotted(tmp_path):
    from bench.goal_ablation import settings

    rows = {name: {"accuracy": 100.0 - 10 * i, "TL": 50.0 + i, "TL_ratio": 1.0 + 0.1 * i, "goal_off_m_p50": 0.5, "tasks": 6}
            for i, (name, _, _) in enumerate(settings())}
    written = write_tables({"table1": {}, "table3": {}, "table4": {}, "ablation": rows}, tmp_path)
    assert sorted(p.name for p in written) == ["ablation.csv", "ablation.md", "ablation.png"]
    table = (tmp_path / "ablation.md").read_text()
    assert "| defaults | 100.0 | 50.0 | 1.0 |" in table and "| gamma=30.0 |" in table
    session = Session(solve_ms=[2.0, 3.0, 40.0])
    session.health = {"sim": [{"loop_ms": 30.0}, {"loop_ms": 500.0}]}
    samples = latency_samples([session])
    assert samples["control_solve"] == [2.0, 3.0, 40.0] and samples["planner_cycle"] == []
    figure = plot_latencies(samples, tmp_path / "latency.png")
    assert figure is not None and figure.stat().st_size > 5000
    assert plot_latencies({"x": []}, tmp_path / "none.png") is None


def test_the_summary_so_far_is_written_after_every_variant(tmp_path):
    import json
    import time

    session = Session(solve_ms=[1.0, 2.0], sim_s=100.0, wall_s=50.0, cpu_s={"sim": 30.0, "perception": 40.0})
    summary = {"table1": {"causalnav": summarise([result("small", True, 1.0)])}, "table3": {}, "table4": {}, "ablation": {}}
    write_summary(summary, {"causalnav": [session]}, tmp_path, time.monotonic(), quiet=True)
    written = json.loads((tmp_path / "summary.json").read_text())
    assert written["realtime_factor"] == 2.0 and written["table4"]["control_solve"]["samples"] == 2
    assert written["cpu_s_per_sim_s"] == {"perception": 0.4, "sim": 0.3, "total": 0.7}
    table4 = (tmp_path / "table4.md").read_text()
    assert "| perception | 0.4 |" in table4 and "Episodes flat out" in table4
    summary["pace"] = 1.0  # --pace 1: Table IV says the episodes ran at the robot's pace
    write_summary(summary, {"causalnav": [session]}, tmp_path, time.monotonic(), quiet=True)
    assert "paced at 1.0x real time" in (tmp_path / "table4.md").read_text()
    assert list(csv.reader((tmp_path / "cpu.csv").open()))[-1] == ["total", "0.7"]
    assert (tmp_path / "table1.md").exists() and (tmp_path / "latency.png").exists()


def _tasks(n):
    return parse_tasks({"tasks": [
        {"id": f"small-00{i}", "instruction": "go to the bench", "range": "small",
         "target": {"lat": 60.0, "lon": 24.0}, "start": {"lat": 60.0001, "lon": 24.0}} for i in range(1, n + 1)]})


def _scored(tasks):
    return [{"stamp": 10.0, "index": i, "task_id": t.id, "range": "small", "success": True, "spl": 0.9,
             "path_length_m": 30.0, "shortest_path_m": 27.0, "collisions": 0, "time_s": 25.0,
             "final_distance_m": 1.0} for i, t in enumerate(tasks)]


def test_a_finished_run_is_taken_back_with_its_scores_and_latencies(tmp_path):
    tasks = _tasks(2)
    variant = VARIANTS["causalnav"]
    work = tmp_path / "runs" / "causalnav-1"
    work.mkdir(parents=True)
    scored = _scored(tasks)
    latency = {"loop_sensor_to_command": [30.0, 40.0], "loop_sweep_to_tracks": [28.0, 40.0], "loop_tick_to_command": [30.0, 9.0],
               "perception_sweep": [20.0], "perception_queue": [1.5], "planner_cycle": [15.0], "control_solve": [2.0, 3.0, 4.0]}
    episodes = {"results": scored, "goals": [], "sim_s": 50.0, "wall_s": 25.0, "latency_ms": latency,
                "finished": True, "why": ""}
    (work / "episodes.json").write_text(json.dumps(episodes))
    session = earlier_run(tmp_path, variant, 1, tasks)
    assert session is not None and session.finished
    assert [r.task_id for r in session.results] == ["small-001", "small-002"]
    assert session.sim_s == 50.0 and session.wall_s == 25.0
    assert latency_samples([session]) == latency  # the tables pool it as a run of this session
    # written back, it reads as it was
    write_run(session, tmp_path / "again.json")
    assert read_run(tmp_path / "again.json") == session
    # another trial, a finished run with a task missing, a run of other tasks or a broken file:
    # nothing to take back
    assert earlier_run(tmp_path, variant, 0, tasks) is None
    (work / "episodes.json").write_text(json.dumps({**episodes, "results": scored[:1]}))
    assert earlier_run(tmp_path, variant, 1, tasks) is None
    (work / "episodes.json").write_text(json.dumps(episodes))
    assert earlier_run(tmp_path, variant, 1, _tasks(3)[1:]) is None
    (work / "episodes.json").write_text("{not json")
    assert earlier_run(tmp_path, variant, 1, tasks) is None


def test_a_run_cut_short_is_taken_back_to_go_on_from_its_first_unscored_task(tmp_path):
    tasks = _tasks(3)
    variant = VARIANTS["flat"]
    work = tmp_path / "runs" / "flat-0"
    work.mkdir(parents=True)
    scored = _scored(tasks)
    goals = [{"index": i, "task_id": t.id, "resolved": "bench", "target": [60.0, 24.0], "refused": None}
             for i, t in enumerate(tasks)]
    cut = {"results": scored[:2], "goals": goals, "sim_s": 80.0, "wall_s": 40.0,
           "latency_ms": {"loop_sensor_to_command": [30.0], "control_solve": [2.0]}, "cpu_s": {"sim": 20.0},
           "finished": False, "why": ""}
    (work / "episodes.json").write_text(json.dumps(cut))
    before = earlier_run(tmp_path, variant, 0, tasks)
    assert before is not None and not before.finished and [r.index for r in before.results] == [0, 1]
    # scores that are not the first of these tasks in order: nothing to go on from
    (work / "episodes.json").write_text(json.dumps({**cut, "results": scored[1:]}))
    assert earlier_run(tmp_path, variant, 0, tasks) is None

    # the resumption scores the third; joined, they are one run of all three
    after = Session(results=[EpisodeResult.model_validate(scored[2])], goals=[{**goals[2], "resolved": "bench again"}],
                    solve_ms=[5.0], health={"sim": [{"loop_ms": 50.0}]}, cpu_s={"sim": 6.0, "planner": 3.0},
                    sim_s=30.0, wall_s=20.0, finished=True)
    whole = joined(before, after)
    assert [r.task_id for r in whole.results] == [t.id for t in tasks] and whole.finished
    # the goal of the episode the first run was cut short in is the resumption's, once
    assert [g["resolved"] for g in whole.goals] == ["bench", "bench", "bench again"]
    assert whole.sim_s == 110.0 and whole.wall_s == 60.0
    assert latency_samples([whole])["loop_sensor_to_command"] == [30.0, 50.0]
    assert latency_samples([whole])["control_solve"] == [2.0, 5.0]
    assert whole.cpu_s == {"sim": 26.0, "planner": 3.0}
    assert joined(None, after) is after


def test_cpu_is_counted_per_process_from_its_first_report_and_per_simulated_second():
    def report(service: str, pid: int, cpu_s: float) -> Health:
        return Health(robot="r", service=service, pid=pid, uptime_s=1.0, cpu_s=cpu_s)

    marks, totals = {}, {}
    for h in (report("sim", 1, 5.0), report("planner", 2, 1.0), report("sim", 1, 9.0), report("planner", 2, 4.0),
              # the planner restarted: a new process, counted from its own first report
              report("planner", 3, 0.5), report("planner", 3, 2.5), report("sim", 1, 11.0)):
        count_cpu(marks, h, totals)
    assert totals == {"sim": 6.0, "planner": 5.0}
    sessions = [Session(cpu_s=totals, sim_s=10.0), Session(cpu_s={"sim": 4.0}, sim_s=10.0),
                Session(sim_s=100.0)]  # a run from before the services reported their CPU: left out
    assert cpu_per_sim_s(sessions) == {"planner": 0.25, "sim": 0.5, "total": 0.75}
    assert cpu_per_sim_s([Session(sim_s=5.0)]) == {}


def test_the_simulator_is_told_the_first_task_through_its_environment(monkeypatch):
    from services.sim.config import SimSettings

    monkeypatch.setenv("CAUSALNAV_SIM__FIRST_TASK", "12")
    assert SimSettings().sim.first_task == 12


def test_every_service_of_a_run_is_put_on_the_one_map_and_episodes_start_on_their_goal(tmp_path, monkeypatch):
    """The harness sets the one `map` (not the simulator's and the graph's alone: the planner
    and retrieval loaded Helsinki while the simulator drove elsewhere), and episodes whose
    clock starts once their goal is posted."""
    from bench.navigation import base_env
    from services.graph.config import GraphSettings
    from services.planner.config import PlannerSettings
    from services.retrieval.config import RetrievalSettings
    from services.sim.config import SimSettings

    town = tmp_path / "town.geojson"
    town.write_text('{"type": "FeatureCollection", "features": []}')
    env = base_env(town, seed=3, trial=1)
    assert env["CAUSALNAV_MAP"] == str(town.resolve()) and env["CAUSALNAV_SIM__EPISODE_START"] == "goal"
    assert not any(k.endswith("__MAP") for k in env)
    monkeypatch.delenv("CAUSALNAV_CONFIG", raising=False)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    assert SimSettings().sim.map == GraphSettings().graph.map == PlannerSettings().planner.map == \
        RetrievalSettings().retrieval.map == town.resolve()
    assert SimSettings().sim.episode_start == "goal"


def test_the_cache_key_knows_a_map_by_its_bytes(tmp_path):
    tasks = tmp_path / "tasks.json"
    tasks.write_text("[]")
    a, b = tmp_path / "a.geojson", tmp_path / "moved" / "a.geojson"
    b.parent.mkdir()
    a.write_text('{"type": "FeatureCollection", "features": []}')
    b.write_bytes(a.read_bytes())
    assert cache_key(a, tasks, 0, {}) == cache_key(b, tasks, 0, {}) != cache_key(None, tasks, 0, {})
    b.write_text('{"type": "FeatureCollection", "features": [], "name": "changed"}')
    assert cache_key(a, tasks, 0, {}) != cache_key(b, tasks, 0, {})


def test_a_route_far_longer_than_the_straight_line_to_its_goal_is_noted_as_suspect(capsys):
    import numpy as np

    from bench.navigation import note_route
    from shared.messages import GlobalPlan

    goals = [{"index": 0, "task_id": "small-001", "goal_id": "g1", "target_xy": [91.0, 0.0]},
             {"index": 1, "task_id": "small-002", "goal_id": "g2", "target_xy": [30.0, 40.0]}]
    note_route(goals, GlobalPlan(goal_id="g1", waypoints=np.array([[0.0, 0.0, 0.0], [91.0, 0.0, 0.0]]),
                                 length_m=234_750.0))
    note_route(goals, GlobalPlan(goal_id="g2", waypoints=np.array([[0.0, 0.0, 0.0], [30.0, 40.0, 0.0]]),
                                 length_m=70.0))
    note_route(goals, GlobalPlan(goal_id="g2", waypoints=np.zeros((2, 3)), length_m=9e9))  # a replan: the first counts
    assert goals[0]["route_m"] == 234750.0 and goals[0]["straight_m"] == 91.0 and goals[0]["suspect_route"]
    assert goals[1]["route_m"] == 70.0 and goals[1]["straight_m"] == 50.0 and "suspect_route" not in goals[1]
    printed = capsys.readouterr().out
    assert "small-001: suspect route: 234750 m" in printed and "91 m away" in printed and "small-002" not in printed


async def test_an_api_that_never_holds_the_graph_is_a_harness_error():
    from bench.navigation import HarnessError, api_holds_the_graph
    from tests.conftest import free_port

    with pytest.raises(HarnessError, match="did not hold the graph within 1 s"):
        await api_holds_the_graph(free_port(), 1.0)  # nothing listens there


def _tasks_file(path, targets):
    from services.sim.tasks import dump_tasks, parse_tasks

    return dump_tasks(parse_tasks([{"id": f"t{i}", "instruction": "go", "range": "small",
                                    "start": {"lat": 60.17, "lon": 24.94}, "target": {"lat": lat, "lon": lon}}
                                   for i, (lat, lon) in enumerate(targets)]), path)


def test_a_coverage_exploration_is_keyed_by_its_area_not_by_the_tasks(tmp_path):
    """Two task files on one area share one exploration; its area, reach and cap each change
    it; the simulator is never given the task file for it. A past-targets exploration is keyed
    by its tasks (it drives past them)."""
    from bench.navigation import Exploration
    from services.sim.exploration import ExploreArea

    one = _tasks_file(tmp_path / "one.json", [(60.171, 24.941)])
    two = _tasks_file(tmp_path / "two.json", [(60.169, 24.939), (60.172, 24.943)])
    plan = Exploration(area=ExploreArea(radius_m=170.0))
    assert cache_key(None, one, 0, {}, plan) == cache_key(None, two, 0, {}, plan)
    for other in (Exploration(area=ExploreArea(radius_m=200.0)), Exploration(area=ExploreArea(radius_m=170.0), km=2.0),
                  Exploration(area=ExploreArea(radius_m=170.0), cover_m=8.0)):
        assert cache_key(None, one, 0, {}, other) != cache_key(None, one, 0, {}, plan)
    assert cache_key(None, one, 1, {}, plan) != cache_key(None, one, 0, {}, plan)
    env = plan.env(one)
    assert "CAUSALNAV_SIM__TASKS" not in env and env["CAUSALNAV_SIM__EXPLORE_ROUTE"] == "coverage"
    assert ExploreArea.model_validate_json(env["CAUSALNAV_SIM__EXPLORE_AREA"]) == plan.area
    past = Exploration(route="past-targets")
    assert cache_key(None, one, 0, {}, past) != cache_key(None, two, 0, {}, past)
    assert past.env(one)["CAUSALNAV_SIM__TASKS"] == str(one.resolve()) and "knows the tasks" in past.label
    assert "blind to the tasks" in plan.label


def test_explore_area_specs(tmp_path):
    from bench.navigation import parse_area
    from services.sim.exploration import ExploreArea
    from services.sim.tasks import load_tasks

    tasks = load_tasks(_tasks_file(tmp_path / "t.json", [(60.171, 24.941), (60.169, 24.945)]))
    assert parse_area("250", tasks, 150.0, True) == ExploreArea(radius_m=250.0)
    assert parse_area("80@60.17,24.94", tasks, 150.0, True) == ExploreArea(radius_m=80.0, centre=(60.17, 24.94))
    assert parse_area("all", tasks, 150.0, True) == ExploreArea()
    # made tasks: their own area and a margin; a given task file: its bounding box and 30 m
    assert parse_area(None, tasks, 150.0, False) == ExploreArea(radius_m=170.0)
    assert parse_area(None, tasks, 0.0, False) == ExploreArea()
    ring = parse_area(None, tasks, 150.0, True).polygon
    lats, lons = [p[0] for p in ring], [p[1] for p in ring]
    assert min(lats) == pytest.approx(60.169 - 30 / 111_320) and max(lats) == pytest.approx(60.171 + 30 / 111_320)
    assert min(lons) < 24.94 and max(lons) > 24.945  # the starts are in it too
    assert parse_area("tasks+0", tasks, 150.0, True).polygon[0] == pytest.approx((60.169, 24.94))
    polygon = tmp_path / "area.geojson"
    polygon.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [24.9, 60.1]}, "properties": {}},
        {"type": "Feature", "properties": {}, "geometry": {"type": "Polygon", "coordinates": [
            [[24.94, 60.17], [24.95, 60.17], [24.95, 60.18], [24.94, 60.17]]]}}]}))
    assert parse_area(str(polygon), tasks, 150.0, True).polygon[:2] == [(60.17, 24.94), (60.17, 24.95)]
    for bad in ("tasks+-5", "nowhere.geojson", "80@60.17"):
        with pytest.raises(ValueError):
            parse_area(bad, tasks, 150.0, True)


def test_tables_carry_the_strict_radius_grounding_and_the_failures(tmp_path):
    from bench.navigation import summarise, write_failures

    def row(task_id, success, final, off, failure, seen=True):
        return {"index": 0, "task_id": task_id, "range": "small", "instruction": f"go to {task_id}", "trial": 0,
                "success": success, "spl": 0.9 if success else 0.0, "collisions": 0, "path_length_m": 40.0,
                "shortest_path_m": 36.0, "timed_out": False, "final_distance_m": final, "resolved_off_m": off,
                "target_seen": seen, "failure": failure, "goal": {"resolved": "bench"}}

    records = [row("a", True, 1.0, 0.5, None), row("b", True, 6.0, 5.0, None), row("c", False, 60.0, 55.0, "wrong target"),
               row("d", False, 80.0, None, "target never seen", seen=False)]
    summary = {"table1": {"causalnav": summarise(records)}}
    small = summary["table1"]["causalnav"]["small"]
    assert small["SR"] == 50.0 and small["SR_3m"] == 25.0 and small["grounding_10m"] == 50.0
    assert small["grounding_3m"] == 25.0 and small["failures"] == {"wrong target": 1, "target never seen": 1}
    write_tables(summary, tmp_path)
    table = (tmp_path / "table1.md").read_text()
    assert "SR 3 m %" in table and "wrong target 1, target never seen 1" in table
    misses = write_failures([{"variant": "causalnav", **r} for r in records if r["failure"]], tmp_path).read_text()
    assert "go to c" in misses and "target never seen" in misses and "go to a" not in misses


def test_a_goal_s_record_keeps_how_it_was_found():
    from bench.navigation import what_resolved

    reply = {"goal_id": "g1", "target": {"node_id": "object/7", "kind": "object", "label": "bin", "score": 0.8,
                                         "relevance": 0.9, "x": 1.0, "y": 2.0, "z": 0.0, "lat": 60.0, "lon": 24.0},
             "summary": "bin, across Main Street from Town Hall", "spatial": {"anchors": [{"node_id": "building/4"}]},
             "explanation": [{"depth": 0, "candidates": 12, "top": [{"id": "a", "label": "A", "relevance": 0.5,
                                                                       "probability": 0.2}] * 5}],
             "degraded": False, "reasons": []}
    record = what_resolved(reply)
    assert record["node_id"] == "object/7" and record["kind"] == "object" and record["score"] == 0.8
    assert record["anchors"] == [{"node_id": "building/4"}] and record["summary"].startswith("bin, across")
    assert record["levels"] == [{"depth": 0, "candidates": 12, "top": [{"id": "a", "label": "A", "relevance": 0.5}] * 3}]
    assert what_resolved(None) == {}


def test_a_table_says_how_its_area_was_explored(tmp_path):
    from bench.navigation import summarise

    row = {"index": 0, "task_id": "a", "range": "small", "success": True, "spl": 1.0, "collisions": 0,
           "path_length_m": 40.0, "shortest_path_m": 40.0, "timed_out": False, "final_distance_m": 1.0}
    write_tables({"table1": {"causalnav": summarise([row])},
                  "exploration_labels": {"table1": "past every target (the route knows the tasks)"}}, tmp_path)
    assert (tmp_path / "table1.md").read_text().startswith("Exploration: past every target (the route knows the tasks).")
