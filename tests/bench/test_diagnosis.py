"""Why an episode missed: the classifier, the grounding figures, whether the target was seen."""

from __future__ import annotations

import json
import sqlite3

import pytest

from bench import diagnosis
from bench.diagnosis import (
    GraphIndex,
    classify,
    diagnose,
    grounding_row,
    resolved_off_m,
    target_seen,
)
from services.sim.tasks import parse_tasks

LAT, LON = 60.17, 24.94
M = 1 / 111_320.0  # a metre of latitude, in degrees


def a_task(id="t1", kind="object", category="bench", name="bench", dlat_m=0.0, target_id=None):
    return parse_tasks([{"id": id, "instruction": f"the {name}", "range": "small",
                         "start": {"lat": LAT - 30 * M, "lon": LON},
                         "target": {"lat": LAT + dlat_m * M, "lon": LON, "name": name, "category": category,
                                    "kind": kind, "id": target_id}}])[0]


def store_with(path, nodes):
    """A graph store as the graph service writes it (its nodes table), holding `nodes`."""
    with sqlite3.connect(path) as db:
        db.execute("CREATE TABLE nodes (id TEXT PRIMARY KEY, kind TEXT NOT NULL, data TEXT NOT NULL, embedding BLOB)")
        for n in nodes:
            db.execute("INSERT INTO nodes VALUES (?, ?, ?, NULL)", (n["id"], n["kind"], json.dumps(n)))
    return path


def obj(id, label, dlat_m, labels=()):
    return {"id": id, "kind": "object", "label": label, "lat": LAT + dlat_m * M, "lon": LON,
            "attributes": {"labels": [label, *labels]}}


def building(map_id, half_m=20.0):
    ring = [LON - half_m * M * 2, LAT - half_m * M, LON + half_m * M * 2, LAT - half_m * M,
            LON + half_m * M * 2, LAT + half_m * M, LON - half_m * M * 2, LAT + half_m * M]
    return {"id": f"building/{map_id}", "kind": "building", "label": "Ateneum", "lat": LAT, "lon": LON,
            "attributes": {"names": ["Ateneum"], "footprint_lonlat": ring}}


def result(success=False, timed_out=False, collisions=0, final=20.0, **extra):
    return {"index": 0, "task_id": "t1", "range": "small", "success": success, "timed_out": timed_out,
            "collisions": collisions, "final_distance_m": final, "spl": 0.9 if success else 0.0,
            "path_length_m": 40.0, "shortest_path_m": 36.0, **extra}


def goal(off_m=None, planner=None, refused=None):
    g = {"index": 0, "target": None if off_m is None else [LAT + off_m * M, LON], "refused": refused,
         "resolved": None if off_m is None else "bench"}
    if planner:
        g["planner"] = {"state": planner, "reason": "", "remaining_m": None}
    return g


def test_each_failure_class_once():
    right = {"target": [LAT, LON], "resolved_off_m": 1.0}
    cases = [
        (result(success=True, final=1.0), right, True, None),
        (result(), {"target": [LAT, LON], "resolved_off_m": 40.0}, True, "wrong target"),
        (result(), {"target": [LAT, LON], "resolved_off_m": 40.0}, False, "target never seen"),
        (result(), {"target": None, "refused": "409 nothing answers"}, True, "no answer"),
        (result(), None, False, "target never seen"),
        (result(), {**right, "planner": {"state": "failed"}}, True, "route or local path failed"),
        (result(timed_out=True), {**right, "planner": {"state": "navigating"}}, True, "timeout"),
        (result(collisions=2), {**right, "planner": {"state": "navigating"}}, True, "collision stop"),
        (result(), {**right, "planner": {"state": "navigating"}}, True, "route or local path failed"),
    ]
    for r, g, seen, expected in cases:
        assert classify(r, g, seen, 10.0) == expected, (r, g, seen)
    assert set(diagnosis.FAILURE_CLASSES) == {c for *_, c in cases if c}


def test_a_target_far_from_everything_explored_is_never_seen_not_a_planner_failure(tmp_path):
    # the exploration mapped benches round the start; the task's bench is 300 m away
    store = store_with(tmp_path / "graph.sqlite", [obj("object/1", "bench", 0.0), obj("object/2", "bin", 290.0)])
    far = a_task(dlat_m=300.0)
    index = GraphIndex.from_store(store)
    assert not target_seen(far, index, 10.0)
    # the goal went to the bench it knew, and the planner then failed: still "never seen"
    [record] = diagnose([result()], [goal(off_m=0.0, planner="failed")], [far], index, 10.0)
    assert record["failure"] == "target never seen" and record["resolved_off_m"] == pytest.approx(300.0, abs=0.5)
    assert record["target_seen"] is False
    # the same miss with the target mapped: the goal was wrong
    near = a_task(dlat_m=3.0)
    [record] = diagnose([result()], [goal(off_m=40.0, planner="failed")], [near], index, 10.0)
    assert record["target_seen"] and record["failure"] == "wrong target"


def test_seen_means_a_node_of_the_target_s_kind_within_the_radius(tmp_path):
    index = GraphIndex.from_store(store_with(tmp_path / "g.sqlite", [
        obj("object/1", "waste basket", 2.0), obj("object/2", "park bench", 14.0, labels=("seat",)),
        obj("object/3", "fire hydrant", 4.0)]))
    assert not target_seen(a_task(category="bench", name="bench"), index, 10.0)  # the bench is 14 m off
    assert target_seen(a_task(category="bench", name="bench"), index, 15.0)  # "park bench" names a bench
    assert target_seen(a_task(category="fire_hydrant", name="hydrant"), index, 10.0)
    assert not target_seen(a_task(category="post_box", name="mailbox"), index, 10.0)  # only other things near


def test_a_building_is_seen_when_the_graph_holds_it_and_reached_at_any_side(tmp_path):
    index = GraphIndex.from_store(store_with(tmp_path / "g.sqlite", [building("way/8033120")]))
    museum = a_task(kind="building", category="museum", name="Ateneum", target_id="way/8033120")
    assert target_seen(museum, index, 10.0)
    assert not target_seen(a_task(kind="building", name="Kiasma", target_id="way/1"), index, 10.0)
    # a goal at the footprint's north side, 20 m from its centre, is on the building
    assert resolved_off_m(museum, [LAT + 20 * M, LON], index) == pytest.approx(0.0, abs=0.5)
    assert resolved_off_m(museum, [LAT + 26 * M, LON], index) == pytest.approx(6.0, abs=0.5)
    assert resolved_off_m(museum, None, index) is None


def test_the_grounding_row_counts_accuracy_strict_success_and_failures():
    records = [
        {**result(success=True, final=1.5), "resolved_off_m": 1.0, "target_seen": True, "failure": None},
        {**result(success=True, final=7.0), "resolved_off_m": 6.0, "target_seen": True, "failure": None},
        {**result(), "resolved_off_m": 50.0, "target_seen": True, "failure": "wrong target"},
        {**result(timed_out=True, final=2.0), "resolved_off_m": 2.0, "target_seen": False, "failure": "timeout"},
    ]
    row = grounding_row(records)
    assert row["grounding_10m"] == 75.0 and row["grounding_3m"] == 50.0
    assert row["SR_3m"] == 25.0  # the timed-out one stood 2 m off, but its time was up
    assert row["SPL_3m"] == pytest.approx(100 * 0.9 / 4, abs=0.1)
    assert row["targets_seen"] == 75.0
    assert row["failures"] == {"wrong target": 1, "timeout": 1}
    assert grounding_row([]) == {}


def test_misses_are_counted_per_instruction_family():
    from bench.diagnosis import by_family

    records = [{**result(success=True, final=1.0), "family": "corner", "resolved_off_m": 1.0, "failure": None},
               {**result(), "family": "corner", "resolved_off_m": 40.0, "failure": "wrong target"},
               {**result(), "family": None, "resolved_off_m": None, "failure": "no answer"}]
    table = by_family(records)
    assert table["corner"] == {"episodes": 2, "SR": 50.0, "grounding_10m": 50.0, "failures": {"wrong target": 1}}
    assert table["unknown"]["failures"] == {"no answer": 1}
