"""SPL as the simulator scores it now, for runs scored before: on the walking path, a
building's l* is the walk to its nearest side where the task file held the way to one door
(`EpisodeRunner.walking_path_m`); on the free way, l* is the shorter of that and the robot's
free way among the buildings and objects (`services.sim.geodesic`, to a building's outline),
as `spl_free` is scored now. SR, CC and TL do not change.

    python -m bench.spl_free_space --tasks bench/results/2026-12-20b/tasks.json \\
        --episodes bench/results/2026-12-22/episodes-causalnav-0.json [more ...] [--map FILE] [--day 1]

Each episode's start is placed as the simulator places it (the same world: map, world seed,
day). Prints each building task whose walk to its nearest side is shorter than the recorded
way, each task whose free way is shorter than its walking path, then SPL per range; the last
line is JSON: {"SPL": {range: %}, "SPL_free": {range: %}, "SPL_recorded": {range: %},
"episodes": n, "buildings_shorter": n, "shorter": n, "free_over_walking_p50": r}.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.navigation import NEW_PER_100M, RANGES, summarise
from services.sim.config import SimOptions
from services.sim.scoring import spl


def ways(tasks_file: Path, map_file: Path | None, seed: int, day: int) -> dict[str, tuple[float, float | None]]:
    """task id → (SPL's walking l*, the robot's shortest free way), as the simulator's episode
    runner has them."""
    from services.sim.__main__ import build

    # the changed world's day as the bench's changed variants make it
    _, sim, runner = build(SimOptions(map=map_file, tasks=tasks_file, seed=seed, day=day, new_objects_per_100m=NEW_PER_100M,
                                      pedestrians=0, vehicles=0, quasi_static=0))
    out = {}
    for placed in runner.tasks:
        outline = runner.outline_of(placed)
        out[placed.task.id] = (runner.walking_path_m(placed, outline),
                               runner.free_path_m(placed, runner.clear_of_obstacles(*placed.start_xy), outline))
    return out


def rescored(results: list[dict[str, Any]], measured: dict[str, tuple[float, float | None]]) -> list[dict[str, Any]]:
    """The results with `shortest_path_m`, `spl`, `free_path_m` and `spl_free` as the simulator
    scores them now (a task not measured: as recorded, its walking path for the free way)."""
    out = []
    for r in results:
        walking, way = measured.get(r["task_id"], (r["shortest_path_m"], None))
        walking = min(walking, r["shortest_path_m"])
        free = walking if way is None else min(walking, way)
        out.append({**r, "shortest_path_m": walking, "spl": spl(r["success"], walking, r["path_length_m"]),
                    "free_path_m": way, "spl_free": spl(r["success"], free, r["path_length_m"])})
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.spl_free_space", description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", type=Path, required=True, help="the task file the runs ran")
    parser.add_argument("--episodes", type=Path, nargs="+", required=True, help="episodes-*.json of those runs")
    parser.add_argument("--map", type=Path, help="OSM PBF or GeoJSON (default: central Helsinki)")
    parser.add_argument("--seed", type=int, default=0, help="the world's seed (the bench's --seed)")
    parser.add_argument("--day", type=int, default=0, help="the world's day (1: the changed world)")
    args = parser.parse_args(argv)
    for path in [args.tasks, *args.episodes]:
        if not path.exists():
            parser.error(f"no file {path}")

    results = [r for path in args.episodes for r in json.loads(path.read_text())["results"]]
    started = time.perf_counter()
    measured = ways(args.tasks, args.map, args.seed, args.day)
    print(f"walking paths and free ways of {len(measured)} tasks in {time.perf_counter() - started:.1f} s")
    recorded = {r["task_id"]: r["shortest_path_m"] for r in results}
    buildings_shorter = 0
    for task_id, (way, _) in sorted(measured.items()):
        if task_id in recorded and way < recorded[task_id] - 0.5:
            buildings_shorter += 1
            print(f"  {task_id}: walk to the building's nearest side {way:.1f} m, recorded {recorded[task_id]:.1f} m")
    walking = {task_id: min(way, recorded[task_id]) for task_id, (way, _) in measured.items() if task_id in recorded}
    free = {task_id: way for task_id, (_, way) in measured.items()}
    ratios = []
    for task_id, way in sorted(free.items()):
        if way is None or task_id not in walking:
            continue
        ratios.append(way / walking[task_id] if walking[task_id] > 0 else 1.0)
        if way < walking[task_id] - 0.5:
            print(f"  {task_id}: free way {way:.1f} m, walking path {walking[task_id]:.1f} m")
    table = summarise(rescored(results, measured))
    before = summarise(results)
    for name in RANGES:
        if name in table:
            print(f"{name}: SPL {table[name]['SPL']} % on the walking path (recorded {before[name]['SPL']} %), "
                  f"{table[name]['SPL_free']} % on the free way ({table[name]['episodes']} episodes)")
    shorter = sum(way is not None and task_id in walking and way < walking[task_id] - 0.5 for task_id, way in free.items())
    print(json.dumps({"SPL": {k: v["SPL"] for k, v in table.items()}, "SPL_free": {k: v["SPL_free"] for k, v in table.items()},
                      "SPL_recorded": {k: v["SPL"] for k, v in before.items()},
                      "episodes": len(results), "buildings_shorter": buildings_shorter, "shorter": shorter,
                      "free_over_walking_p50": round(float(np.median(ratios)), 3) if ratios else None}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
