"""SPL on the free way for runs scored before episodes carried it: each episode's l* taken
as the shorter of its walking path and the robot's free way among the buildings and objects
(`services.sim.geodesic`, to a building's outline for a building), as the simulator scores
`spl_free` now; SR, CC, TL and SPL on the walking path do not change.

    python -m bench.spl_free_space --tasks bench/results/2026-12-20b/tasks.json \\
        --episodes bench/results/2026-12-22/episodes-causalnav-0.json [more ...] [--map FILE] [--day 1]

Each episode's start is placed as the simulator places it (the same world: map, world seed,
day). Prints each task whose free way is shorter than its walking path, then SPL both ways
per range; the last line is JSON: {"SPL": {range: %}, "SPL_free": {range: %}, "episodes": n,
"shorter": n, "free_over_walking_p50": r}.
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


def free_ways(tasks_file: Path, map_file: Path | None, seed: int, day: int) -> dict[str, float | None]:
    """task id → the robot's shortest free way, as the simulator's episode runner has it."""
    from services.sim.__main__ import build

    # the changed world's day as the bench's changed variants make it
    _, sim, runner = build(SimOptions(map=map_file, tasks=tasks_file, seed=seed, day=day, new_objects_per_100m=NEW_PER_100M,
                                      pedestrians=0, vehicles=0, quasi_static=0))
    out = {}
    for placed in runner.tasks:
        target = placed.task.target
        outline = next((b.footprint for b in sim.world.buildings if b.id == target.id), None) \
            if target.kind == "building" and target.id else None
        out[placed.task.id] = runner.free_path_m(placed, runner.clear_of_obstacles(*placed.start_xy), outline)
    return out


def rescored(results: list[dict[str, Any]], free: dict[str, float | None]) -> list[dict[str, Any]]:
    """The results with `free_path_m` and `spl_free` as the simulator scores them now (a task
    with no free way measured: its walking path)."""
    out = []
    for r in results:
        way = free.get(r["task_id"])
        shortest = r["shortest_path_m"] if way is None else min(r["shortest_path_m"], way)
        out.append({**r, "free_path_m": way, "spl_free": spl(r["success"], shortest, r["path_length_m"])})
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
    free = free_ways(args.tasks, args.map, args.seed, args.day)
    print(f"free ways of {len(free)} tasks in {time.perf_counter() - started:.1f} s")
    walking = {r["task_id"]: r["shortest_path_m"] for r in results}
    ratios = []
    for task_id, way in sorted(free.items()):
        if way is None or task_id not in walking:
            continue
        ratios.append(way / walking[task_id] if walking[task_id] > 0 else 1.0)
        if way < walking[task_id] - 0.5:
            print(f"  {task_id}: free way {way:.1f} m, walking path {walking[task_id]:.1f} m")
    table = summarise(rescored(results, free))
    for name in RANGES:
        if name in table:
            print(f"{name}: SPL {table[name]['SPL']} % on the walking path, {table[name]['SPL_free']} % on the free way "
                  f"({table[name]['episodes']} episodes)")
    shorter = sum(way is not None and task_id in walking and way < walking[task_id] - 0.5 for task_id, way in free.items())
    print(json.dumps({"SPL": {k: v["SPL"] for k, v in table.items()}, "SPL_free": {k: v["SPL_free"] for k, v in table.items()},
                      "episodes": len(results), "shorter": shorter,
                      "free_over_walking_p50": round(float(np.median(ratios)), 3) if ratios else None}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
