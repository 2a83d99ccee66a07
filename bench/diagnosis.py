"""Why an episode missed: what the goal resolved to against the truth, whether the target was in
the explored graph at all, and one failure class per miss.

The classes, in the order they are decided:
- `no answer`: the API refused the goal (nothing it holds answers it) and the target was in
  the graph; `target never seen` if it was not.
- `wrong target`: the goal resolved more than the success radius from the truth and the
  target was in the graph; `target never seen` if it was not (the system could not know it).
- `route or local path failed`: the goal was right, and the planner failed it or the robot
  stopped short and stood (the navigator gave up).
- `collision stop`: the goal was right and the robot stopped short after a contact.
- `timeout`: the goal was right and the time ran out while it drove.

The truth is the scorer's alone: the episode's target (its lat/lon, and for a building its
footprint from the map layer of the graph). Nothing here reaches the stack.

Whether the target was seen: for an object, the explored graph holds an object node (from
perception) or a place (from the map: a stop) within the success radius whose labels name the
target's kind (any such node there, when the task names no kind); for a building, the graph
holds it (buildings come from the map).
"""

from __future__ import annotations

import json
import math
import sqlite3
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from shapely.geometry import Point, Polygon

from services.sim.tasks import Task
from shared.geodesy import haversine_m

FAILURE_CLASSES = ("wrong target", "target never seen", "no answer", "route or local path failed", "timeout",
                   "collision stop")
GROUNDING_RADII_M = (10.0, 3.0)
EARTH_M_PER_DEG = 111_320.0


def normalised(text: str | None) -> str:
    return " ".join((text or "").lower().replace("_", " ").replace("-", " ").split())


@dataclass(frozen=True)
class GraphNode:
    node_id: str
    kind: str
    lat: float
    lon: float
    labels: tuple[str, ...]
    footprint: tuple[tuple[float, float], ...] = ()  # (lon, lat) ring, for a building


@dataclass
class GraphIndex:
    """The explored graph's objects and buildings, read from its SQLite store."""

    objects: list[GraphNode] = field(default_factory=list)
    buildings: dict[str, GraphNode] = field(default_factory=dict)  # by the map's id (way/123)

    @classmethod
    def from_store(cls, store: Path) -> GraphIndex:
        index = cls()
        with sqlite3.connect(f"file:{store}?mode=ro", uri=True) as db:
            if db.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND name='nodes'").fetchone() is None:
                return index
            for kind, data in db.execute("SELECT kind, data FROM nodes WHERE kind IN ('object', 'building', 'place')"):
                index.add(kind, json.loads(data))
        return index

    def add(self, kind: str, data: dict[str, Any]) -> None:
        lat, lon = data.get("lat"), data.get("lon")
        if lat is None or lon is None:
            return
        attributes = data.get("attributes") or {}
        labels = tuple(normalised(x) for x in [data.get("label"), *attributes.get("labels", []),
                                               *attributes.get("names", []), attributes.get("place_kind")] if x)
        if kind in ("object", "place"):  # a place (a stop, a cafe) the graph holds from the map
            self.objects.append(GraphNode(data["id"], kind, float(lat), float(lon), labels))
        elif kind == "building":
            flat = attributes.get("footprint_lonlat") or []
            ring = tuple((float(flat[i]), float(flat[i + 1])) for i in range(0, len(flat) - 1, 2))
            map_id = data["id"].removeprefix("building/")
            self.buildings[map_id] = GraphNode(data["id"], kind, float(lat), float(lon), labels, ring)


def _local_xy(lat0: float, lon0: float, lat: float, lon: float) -> tuple[float, float]:
    """Metres east and north of (lat0, lon0): an equirectangular projection, exact enough
    within a few hundred metres."""
    return ((lon - lon0) * EARTH_M_PER_DEG * math.cos(math.radians(lat0)), (lat - lat0) * EARTH_M_PER_DEG)


def names_the_kind(node: GraphNode, task: Task) -> bool:
    wanted = {normalised(task.target.category), normalised(task.target.name)} - {""}
    if not wanted:
        return True
    return any(w == label or w in label.split() or label in wanted for w in wanted for label in node.labels)


def target_seen(task: Task, graph: GraphIndex, radius_m: float) -> bool:
    """Whether the explored graph holds the task's target (see the module's docstring)."""
    target = task.target
    if target.kind == "building":
        return bool(target.id) and target.id in graph.buildings
    return any(haversine_m(n.lat, n.lon, target.lat, target.lon) <= radius_m and names_the_kind(n, task)
               for n in graph.objects)


def resolved_off_m(task: Task, goal_latlon: Sequence[float] | None, graph: GraphIndex) -> float | None:
    """How far the goal resolved from the truth: from the target's point, or for a building
    the graph holds, from its footprint (any side of it is the building); None without a goal."""
    if goal_latlon is None:
        return None
    lat, lon = float(goal_latlon[0]), float(goal_latlon[1])
    target = task.target
    off = haversine_m(lat, lon, target.lat, target.lon)
    building = graph.buildings.get(target.id or "") if target.kind == "building" else None
    if building is not None and len(building.footprint) >= 3:
        ring = Polygon([_local_xy(target.lat, target.lon, la, lo) for lo, la in building.footprint])
        if ring.is_valid:
            off = min(off, float(ring.distance(Point(_local_xy(target.lat, target.lon, lat, lon)))))
    return float(off)


def classify(result: dict[str, Any], goal: dict[str, Any] | None, seen: bool, radius_m: float) -> str | None:
    """The failure class of one episode (None: it succeeded). `result`: the episode's score
    (success, timed_out, collisions); `goal`: the harness's record of its goal (target,
    resolved_off_m, planner), None or a refusal if none was made."""
    if result.get("success"):
        return None
    if goal is None or goal.get("target") is None:
        return "no answer" if seen else "target never seen"
    off = goal.get("resolved_off_m")
    if off is None or off > radius_m:
        return "wrong target" if seen else "target never seen"
    planner = (goal.get("planner") or {}).get("state")
    if planner == "failed":
        return "route or local path failed"
    if result.get("timed_out"):
        return "timeout"
    if result.get("collisions", 0) > 0:
        return "collision stop"
    return "route or local path failed"  # it stood short of a right goal: the navigator gave up


def diagnose(results: Iterable[dict[str, Any]], goals: Iterable[dict[str, Any]], tasks: Sequence[Task],
             graph: GraphIndex, radius_m: float) -> list[dict[str, Any]]:
    """Per scored episode: its score's fields, what its goal resolved to and how far from the
    truth, whether its target was seen in exploration, and its failure class."""
    by_index = {g["index"]: g for g in goals}
    by_id = {t.id: t for t in tasks}
    records = []
    for r in results:
        task = by_id.get(r["task_id"])
        goal = by_index.get(r.get("index"))
        seen = target_seen(task, graph, radius_m) if task is not None else False
        off = resolved_off_m(task, goal.get("target") if goal else None, graph) if task is not None else None
        if goal is not None and off is not None:
            goal = {**goal, "resolved_off_m": round(off, 1)}
        records.append({**r, "goal": goal, "target_seen": seen, "resolved_off_m": None if off is None else round(off, 1),
                        "family": task.family if task is not None else None,
                        "failure": classify(r, goal, seen, radius_m)})
    return records


def by_family(records: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per instruction family (the task maker's, "unknown" for a task without one): episodes,
    SR (%), grounding at 10 m (%) and the failures by class."""
    table: dict[str, dict[str, Any]] = {}
    for family in sorted({r.get("family") or "unknown" for r in records}):
        rows = [r for r in records if (r.get("family") or "unknown") == family]
        row = grounding_row(rows)
        table[family] = {"episodes": len(rows), "SR": round(100.0 * float(np.mean([bool(r["success"]) for r in rows])), 1),
                         "grounding_10m": row["grounding_10m"], "failures": row["failures"]}
    return table


def success_within(record: dict[str, Any], radius_m: float) -> bool:
    """Success at a stricter radius: the episode ended with the robot standing that near the
    target (an episode that did not time out ended with the robot still)."""
    return not record.get("timed_out") and float(record.get("final_distance_m", math.inf)) <= radius_m


def spl_within(record: dict[str, Any], radius_m: float) -> float:
    if not success_within(record, radius_m):
        return 0.0
    shortest, path = float(record.get("shortest_path_m") or 0.0), float(record.get("path_length_m") or 0.0)
    return shortest / max(shortest, path) if max(shortest, path) > 0 else 1.0


def grounding_row(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Of one range's episodes: grounding accuracy at 10 m and 3 m (%), SR and SPL at 3 m (%),
    the targets seen in exploration (%) and the failures by class."""
    n = len(records)
    if not n:
        return {}
    offs = [r.get("resolved_off_m") for r in records]
    row: dict[str, Any] = {}
    for radius in GROUNDING_RADII_M:
        row[f"grounding_{radius:.0f}m"] = round(100.0 * sum(o is not None and o <= radius for o in offs) / n, 1)
    row["SR_3m"] = round(100.0 * float(np.mean([success_within(r, 3.0) for r in records])), 1)
    row["SPL_3m"] = round(100.0 * float(np.mean([spl_within(r, 3.0) for r in records])), 1)
    row["targets_seen"] = round(100.0 * sum(bool(r.get("target_seen")) for r in records) / n, 1)
    counts = Counter(r["failure"] for r in records if r.get("failure"))
    row["failures"] = {c: counts[c] for c in FAILURE_CLASSES if counts[c]}
    return row
