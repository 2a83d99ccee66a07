# ruff: noqa: I001  (services.sim is imported before numpy on purpose)
"""The planner on a simulator run: cycle time, local-plan success, and the ghost cells the
hashed map leaves against a naive accumulating map.

    python -m bench.planner [--length 150] [--seed 0] [--movers perception|truth] [--quick]

The busy default campus (central Helsinki: 300 people, 40 cars, 60 parked things) is driven
by the simulator's autopilot along a `--length` metre route; the planner core
(`services.planner.core.Navigator`, no bus) rides along with the goal at the route's end. Every
tick it takes the sweep, the ego state and the mover tracks as the service would get them —
from the perception core (`--movers perception`, the default: its ego estimate and its LiDAR
mover tracks) or from the simulator's truth (`--movers truth`) — and runs one cycle: the sweep
into the hashed voxel map, the global plan (once), the local path (kept while free and
followed, else searched to the look-ahead point), smoothing and stamping. A naive map (every
return kept, nothing cleared) takes the same sweeps.

* `cycle_ms_p50`, `cycle_ms_p95`: one cycle's wall time (target p95 ≤ 100 ms at 10 Hz), with
  `map_ms_p95` (the sweep into the map) and `search_ms_p95` (cycles that searched a new local
  path) apart;
* `plan_success_rate`: the share of navigating cycles that produced a local trajectory;
  `local_searches`, `local_resumed`: cycles that searched a new local path, and that kept the
  one being followed;
* `ghost_cells_hashed`, `ghost_cells_naive`: every 50 ticks, the occupied 0.2 m cells within
  15 m of the robot where the world has nothing now — no building, no static object (their
  footprints grown by 0.3 m) and no mover standing there (its box grown by 0.5 m) — summed.

The last line of stdout is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import services.sim  # noqa: F401  (first: the services' thread settings precede numpy)
import numpy as np
import shapely

from bench.perception import BUSY, feed_ego, pct
from services.planner.core import Navigator, NavigatorConfig
from services.planner.global_route import GlobalPlanner, MapRouter
from services.perception.config import PerceptionOptions
from services.perception.pipeline import Perception
from services.planner.voxel_map import NaiveVoxelMap, warm_up
from services.sim.autopilot import follow, long_route, start_state
from services.sim.core import Simulation, SimulationConfig
from shared.geometry import pose_matrix, transform_points
from shared.messages import EgoState, MoverTracks, NavGoal, NavState, Vec3
from shared.world import load_world

TARGET_P95_MS = 100.0
GHOST_RADIUS_M = 15.0


def ghosts(occupied: set[tuple[int, int]], voxel_m: float, here: tuple[float, float], static, movers) -> int:
    cells = np.array(sorted(occupied), float).reshape(-1, 2)
    if not len(cells):
        return 0
    centres = (cells + 0.5) * voxel_m
    near = np.hypot(centres[:, 0] - here[0], centres[:, 1] - here[1]) <= GHOST_RADIUS_M
    points = shapely.points(centres[near])
    standing = static if movers is None else shapely.union(static, movers)
    return int((~shapely.contains_xy(standing, centres[near][:, 0], centres[near][:, 1])).sum()) if len(points) else 0


def mover_shapes(truth) -> Any:
    boxes = []
    for track in truth.tracks:
        b = track.box
        poly = shapely.box(-b.size.x / 2, -b.size.y / 2, b.size.x / 2, b.size.y / 2)
        poly = shapely.affinity.rotate(poly, b.yaw, use_radians=True)
        boxes.append(shapely.affinity.translate(poly, b.center.x, b.center.y).buffer(0.5))
    return shapely.union_all(boxes) if boxes else None


def run(args: argparse.Namespace) -> dict[str, Any]:
    import shapely.affinity  # noqa: F401  (mover_shapes)

    t = time.perf_counter()
    world = load_world(args.map, seed=args.seed)
    route = long_route(world.walk_network.largest_component(), (0.0, 0.0), args.length, np.random.default_rng(args.seed))
    static = shapely.union_all([b.footprint for b in world.buildings] + [o.footprint() for o in world.objects]).buffer(0.3)
    print(f"world and route in {time.perf_counter() - t:.1f} s; route {len(route)} points", flush=True)
    sim = Simulation(world, SimulationConfig(crowd=BUSY), seed=args.seed, start=start_state(route))
    T_base_lidar = sim.config.lidar.T_base_lidar
    perception = None
    if args.movers == "perception":
        perception = Perception(PerceptionOptions(), world.frame, T_base_lidar)
        perception.on_camera_info(sim.camera.info())
    nav = Navigator(NavigatorConfig(), lambda: GlobalPlanner([MapRouter(world.walk_network)]), T_base_lidar)
    naive = NaiveVoxelMap(nav.config.voxel)
    end = route[-1]
    nav.on_goal(NavGoal(goal_id="bench", target=Vec3(x=float(end[0]), y=float(end[1])), tolerance_m=2.0))
    cycle_ms: list[float] = []
    map_ms: list[float] = []
    search_ms: list[float] = []
    produced = navigating = 0
    ghost_hashed = ghost_naive = 0
    warm_up()  # as the service does before its first sweep: no compiling inside a cycle
    started = time.perf_counter()
    try:
        for n, out in enumerate(follow(sim, route, speed=1.3), start=1):
            cloud = out.messages["lidar"]
            if perception is None:
                ego, movers = EgoState(stamp=out.stamp, pose=out.truth_robot.pose), out.truth_agents
            else:
                feed_ego(perception, out.messages, gnss=True)
                tracks = [m for m in perception.on_cloud(cloud) if isinstance(m, MoverTracks)]
                ego = perception.ego_state(out.stamp)
                movers = tracks[-1] if tracks else None
                if ego is None:
                    continue
            pose = ego.pose
            nav.on_ego(ego)
            nav.on_cloud(cloud)
            if movers is not None:
                nav.on_movers(movers)
            searches = nav.counts["local_plans"] + nav.counts["local_failures"]
            t = time.perf_counter()
            step = nav.step(out.stamp)
            cycle_ms.append((time.perf_counter() - t) * 1e3)
            map_ms.append(nav.last_map_ms)
            if nav.counts["local_plans"] + nav.counts["local_failures"] > searches:
                search_ms.append(cycle_ms[-1])
            if step.status.state == NavState.NAVIGATING:
                navigating += 1
                produced += step.trajectory is not None
            T = pose_matrix(pose) @ T_base_lidar
            naive.insert(transform_points(np.asarray(cloud.points, float), T), T[:3, 3], ground_z=pose.z)
            if n % 50 == 0:
                shapes = mover_shapes(out.truth_agents)
                here = (out.truth_robot.pose.x, out.truth_robot.pose.y)
                ghost_hashed += ghosts(nav.map.occupied_cells_2d(pose.z), nav.config.voxel.voxel_m, here, static, shapes)
                ghost_naive += ghosts(naive.occupied_cells_2d(pose.z), naive.config.voxel_m, here, static, shapes)
            if n % 250 == 0:
                print(f"  {n} ticks, {sim.path.length_m:.0f} m, cycle p50 {np.median(cycle_ms):.1f} ms, ghosts so far "
                      f"{ghost_hashed} hashed / {ghost_naive} naive ({time.perf_counter() - started:.0f} s)", flush=True)
            if step.status.state == NavState.REACHED:
                print(f"  the planner says reached at tick {n}", flush=True)
                break
            if step.status.state == NavState.FAILED:
                print(f"  the planner says failed {step.status.reason!r} at tick {n}; the goal again", flush=True)
                nav.on_goal(NavGoal(goal_id="bench", target=Vec3(x=float(end[0]), y=float(end[1])), tolerance_m=2.0))
    finally:
        if perception is not None:
            perception.close()
    rate = produced / navigating if navigating else None
    print(f"cycle: p50 {pct(cycle_ms, 50)} ms, p95 {pct(cycle_ms, 95)} ms (target p95 <= {TARGET_P95_MS:.0f}) over "
          f"{len(cycle_ms)} cycles; the map update p50 {pct(map_ms, 50)} ms, p95 {pct(map_ms, 95)} ms; cycles with "
          f"a new local search p50 {pct(search_ms, 50)} ms, p95 {pct(search_ms, 95)} ms", flush=True)
    print(f"local trajectories in {produced} of {navigating} navigating cycles; {nav.counts}; ghost cells "
          f"{ghost_hashed} hashed vs {ghost_naive} naive; movers from {args.movers}", flush=True)
    return {"cycle_ms_p50": pct(cycle_ms, 50), "cycle_ms_p95": pct(cycle_ms, 95),
            "cycle_p95_pass": bool(cycle_ms) and pct(cycle_ms, 95) <= TARGET_P95_MS,
            "map_ms_p95": pct(map_ms, 95), "search_ms_p95": pct(search_ms, 95),
            "plan_success_rate": None if rate is None else round(rate, 3),
            "local_searches": nav.counts["local_plans"] + nav.counts["local_failures"],
            "local_resumed": nav.counts["local_resumed"],
            "ghost_cells_hashed": ghost_hashed, "ghost_cells_naive": ghost_naive,
            "movers": args.movers, "reached": nav.state == NavState.REACHED,
            "route_m": round(sim.path.length_m, 1), "ticks": len(cycle_ms)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.planner", description=__doc__.split("\n\n")[0])
    parser.add_argument("--length", type=float, default=150.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--map", type=Path, default=None)
    parser.add_argument("--movers", choices=("perception", "truth"), default="perception",
                        help="the ego state and mover tracks: perception's (as the service), or the simulator's truth")
    parser.add_argument("--quick", action="store_true", help="a 40 m route: a smoke run")
    args = parser.parse_args(argv)
    if args.quick:
        args.length = 40.0
    print(json.dumps(run(args)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
