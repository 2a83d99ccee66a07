# ruff: noqa: I001  (services.sim is imported before numpy on purpose)
"""The Embodied Graph: update time and memory against its size, and the corridor filter
against the velocity filter on the same simulator run.

    python -m bench.graph [--sizes 1000,10000,100000] [--length 300] [--seed 0] [--quick]

**Scale** (each size in a fresh process, so its memory is its own). N objects stand over a
square at one object per 100 m² (a dense campus), their labels drawn from the simulator's
catalogue with its paraphrases; they enter the graph core through `on_objects` as a robot
would report them. Then, per cycle, the robot drives one second (10 camera frames, each
re-observing the objects within 15 m of it with 5 cm of noise, now and then a new one, and 10
ego states) and the core's `cycle()` runs: association, ego trail, hierarchy over the regions
that changed, the delta. `update_ms` is that cycle's wall time (the frames and the cycle),
p50 and p95 over the cycles; `commit_ms` the SQLite commit of its delta; `rebuild_s` a full
re-clustering of everything; `rss_mb` the process's peak resident memory. For reference,
scipy's full linkage of the same 10k positions (what a non-incremental hierarchy costs).

**Filters.** The simulator's busy campus (the default world; 300 people, 40 cars, 60 parked
cars, carts and scooters that park for 1–10 minutes and move on) is driven along a
`--length` metre route by the autopilot, then again with restless parking (120 parked things
that stand 5–40 s: intermittent movers, the case the corridor filter is for); the real perception core turns its sensors into ego
states, mover tracks and object observations; three graph cores take the same messages: the
corridor filter, the velocity filter and no filter. At the end, an object node is **false**
when no static object of the world lies within 1.5 m and no mover stands there now (a car
still parked at the end is rightly in the graph); a **lost** node is a static object the
unfiltered graph has a node for and the filtered one does not.

The last line of stdout is one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import resource
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import services.sim  # noqa: F401  (first: the services' thread settings precede numpy)
import numpy as np

from bench.perception import BUSY, pct
from services.graph.config import GraphCoreConfig
from services.graph.core import EmbodiedGraph, buildings_from_world
from services.graph.store import GraphStore
from services.perception.config import PerceptionOptions
from services.perception.pipeline import Perception
from services.sim.agents import CrowdConfig
from services.sim.autopilot import follow, long_route, start_state
from services.sim.core import Simulation, SimulationConfig
from shared.embedding import default_embedder
from shared.geodesy import EnuFrame
from shared.messages import Box3D, EgoState, NodeKind, ObjectObservation, ObjectObservations, Pose, Vec3
from shared.world import load_world
from shared.world.labels import CATEGORIES

DENSITY_PER_M2 = 0.01
CYCLES = 30
FRAME = EnuFrame(60.1699, 24.9384)
TARGET_UPDATE_MS_10K = 50.0


def rss_mb() -> float:
    """Peak resident memory of this process."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def rss_now_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def vocabulary() -> list[tuple[str, ...]]:
    """Each catalogue category as its names (label first, then paraphrases)."""
    return [(c.label, *c.paraphrases) for c in CATEGORIES.values()]


def observation(track: int, label: str, x: float, y: float, size: tuple[float, float, float]) -> ObjectObservation:
    box = Box3D(center=Vec3(x=x, y=y, z=size[2] / 2), size=Vec3(x=size[0], y=size[1], z=size[2]))
    return ObjectObservation(track_id=track, label=label, labels=[label], score=0.8, box=box,
                             position=Vec3(x=x, y=y, z=size[2] / 2), points=20)


# --- scale --------------------------------------------------------------------------------


def scale(n: int, seed: int) -> dict[str, Any]:
    """One size, in this process."""
    rng = np.random.default_rng(seed)
    names = vocabulary()
    embedder = default_embedder()
    embedder.embed([name for group in names for name in group])  # the model loads once, outside the timings
    base_rss = rss_mb()
    side = math.sqrt(n / DENSITY_PER_M2)
    xy = rng.uniform(0, side, (n, 2))
    kind = rng.integers(0, len(names), n)
    sizes = [tuple(c.size) for c in CATEGORIES.values()]
    config = GraphCoreConfig(temporal_window=False, dynamic_filter="none")
    graph = EmbodiedGraph(config, embedder, FRAME)
    t = time.perf_counter()
    for start in range(0, n, 20):  # as if seen 20 at a time
        batch = range(start, min(start + 20, n))
        graph.on_objects(ObjectObservations(stamp=start / 200.0, observations=[
            observation(i, names[kind[i]][0], xy[i, 0], xy[i, 1], sizes[kind[i]]) for i in batch]))
    insert_s = time.perf_counter() - t
    t = time.perf_counter()
    graph.cycle(n / 200.0)  # the first cycle clusters everything
    first_cycle_s = time.perf_counter() - t
    objects = sum(1 for node in graph.nodes.values() if node.kind == NodeKind.OBJECT)
    clusters = sum(1 for node in graph.nodes.values() if node.kind == NodeKind.CLUSTER)
    print(f"  {n} objects over {side:.0f} m x {side:.0f} m: inserted in {insert_s:.1f} s, first cycle (everything "
          f"clustered) {first_cycle_s:.1f} s; {objects} object nodes, {clusters} clusters", flush=True)

    store_dir = tempfile.mkdtemp(prefix="bench-graph-")
    store = GraphStore(Path(store_dir) / "graph.sqlite")
    t = time.perf_counter()
    store.replace(graph.snapshot())
    store_s = time.perf_counter() - t

    # the robot drives a straight line through the middle at 1.5 m/s
    stamp = n / 200.0 + 1.0
    x, y = side * 0.25, side * 0.5
    update_ms, commit_ms = [], []
    next_track = n
    for _ in range(CYCLES):
        spent = 0.0  # the graph's time only: making the bench's messages is not the graph's work
        for _frame in range(10):
            stamp += 0.1
            x += 0.15
            near = graph.associator.around(x, y, 15.0)
            seen = [observation(int(node.id.split("/")[1]), node.label, node.position[0] + rng.normal(0, 0.05),
                                node.position[1] + rng.normal(0, 0.05), (node.box.size.x, node.box.size.y, node.box.size.z))
                    for node in near]
            if rng.random() < 0.2:  # now and then something new
                k = int(rng.integers(len(names)))
                seen.append(observation(next_track, names[k][0], x + rng.uniform(-10, 10), y + rng.uniform(-10, 10), sizes[k]))
                next_track += 1
            ego, frame = EgoState(stamp=stamp, pose=Pose(x=x, y=y), velocity=Vec3(x=1.5)), ObjectObservations(stamp=stamp, observations=seen)
            t = time.perf_counter()
            graph.on_ego(ego)
            graph.on_objects(frame)
            spent += time.perf_counter() - t
        t = time.perf_counter()
        delta = graph.cycle(stamp)
        update_ms.append((spent + time.perf_counter() - t) * 1e3)
        if delta is not None:
            t = time.perf_counter()
            store.commit(delta)
            commit_ms.append((time.perf_counter() - t) * 1e3)
    t = time.perf_counter()
    graph.hierarchy.rebuild()
    rebuild_s = time.perf_counter() - t
    store.close()
    out = {
        "n": n, "update_ms_p50": pct(update_ms, 50), "update_ms_p95": pct(update_ms, 95),
        "commit_ms_p50": pct(commit_ms, 50), "rebuild_s": round(rebuild_s, 2), "store_snapshot_s": round(store_s, 2),
        "insert_s": round(insert_s, 2), "rss_mb": round(rss_mb(), 1), "rss_mb_now": round(rss_now_mb(), 1),
        "rss_mb_base": round(base_rss, 1),
        "clusters": clusters, "observed_per_cycle": 10 * len(near),
    }
    print(f"  cycle (10 frames of ~{len(near)} objects + 10 ego states + hierarchy + delta): p50 {out['update_ms_p50']} ms, "
          f"p95 {out['update_ms_p95']} ms; commit p50 {out['commit_ms_p50']} ms; full re-clustering {rebuild_s:.2f} s; "
          f"snapshot to SQLite {store_s:.2f} s; peak RSS {out['rss_mb']} MB, {out['rss_mb_now']} MB at the end "
          f"({base_rss:.0f} MB before the graph)", flush=True)
    return out


def scipy_linkage(n: int, seed: int) -> dict[str, Any]:
    from scipy.cluster.hierarchy import linkage

    xy = np.random.default_rng(seed).uniform(0, math.sqrt(n / DENSITY_PER_M2), (n, 2))
    base = rss_mb()
    t = time.perf_counter()
    linkage(xy, method="average")
    return {"n": n, "linkage_s": round(time.perf_counter() - t, 2), "rss_mb": round(rss_mb(), 1), "rss_mb_base": round(base, 1)}


def in_child(what: str, n: int, seed: int) -> dict[str, Any]:
    """Run one measurement in a fresh interpreter: its peak memory is its own."""
    done = subprocess.run([sys.executable, "-m", "bench.graph", "--child", what, "--sizes", str(n), "--seed", str(seed)],
                          capture_output=True, text=True, check=False)
    lines = done.stdout.strip().splitlines()
    for line in lines[:-1]:
        print(line, flush=True)
    if done.returncode != 0 or not lines:
        raise RuntimeError(f"bench.graph child {what} {n} failed:\n{done.stderr[-2000:]}")
    return json.loads(lines[-1])


# --- filters ------------------------------------------------------------------------------


# Parked cars, carts and scooters that stand for seconds, not minutes: the intermittent movers
# whose parked-time nodes the corridor filter exists to remove.
RESTLESS = dataclasses.replace(BUSY, quasi_static=120, quasi_static_dwell_s=(5.0, 40.0))


def filters(args: argparse.Namespace, crowd: CrowdConfig) -> dict[str, Any]:
    world = load_world(args.map, seed=args.seed)
    route = long_route(world.walk_network.largest_component(), (0.0, 0.0), args.length, np.random.default_rng(args.seed))
    sim = Simulation(world, SimulationConfig(crowd=crowd), seed=args.seed, start=start_state(route))
    perception = Perception(PerceptionOptions(), world.frame, sim.config.lidar.T_base_lidar, timer=time.perf_counter)
    perception.on_camera_info(sim.camera.info())
    buildings = buildings_from_world(world)
    embedder = default_embedder()
    graphs = {name: EmbodiedGraph(GraphCoreConfig(dynamic_filter=name), embedder, world.frame, buildings)
              for name in ("corridor", "velocity", "none")}
    for graph in graphs.values():
        graph.on_camera_info(sim.camera.info(), sim.config.lidar.T_base_lidar)
    started = time.perf_counter()
    for n, out in enumerate(follow(sim, route, speed=1.3), start=1):
        m = out.messages
        produced = perception.on_gnss(m["gnss"]) if "gnss" in m else []
        produced += perception.on_imu(m["imu"]) + perception.on_odometry(m["wheel_odometry"])
        produced += perception.on_cloud(m["lidar"])
        if "camera_detections" in m:
            produced += perception.on_detections(m["camera_detections"])
        for message in produced:
            for graph in graphs.values():
                graph.on_message(message)
        if n % 10 == 0:
            for graph in graphs.values():
                graph.cycle(out.stamp)
        if n % 500 == 0:
            print(f"  {n} ticks, {sim.path.length_m:.0f} m ({time.perf_counter() - started:.0f} s)", flush=True)
    perception.close()
    agents_now = out.truth_agents.tracks
    static = np.array([o.position[:2] for o in world.objects]) if world.objects else np.zeros((0, 2))
    static_ids = [o.id for o in world.objects]

    def nearest_static(x: float, y: float) -> str | None:
        if not len(static):
            return None
        d = np.hypot(static[:, 0] - x, static[:, 1] - y)
        k = int(np.argmin(d))
        return static_ids[k] if d[k] <= 1.5 else None

    def mover_there(x: float, y: float) -> bool:
        return any(math.hypot(a.box.center.x - x, a.box.center.y - y) <= max(a.box.size.x, a.box.size.y) / 2 + 1.0
                   for a in agents_now)

    scored: dict[str, dict[str, Any]] = {}
    for name, graph in graphs.items():
        nodes = [node for node in graph.nodes.values() if node.kind == NodeKind.OBJECT]
        matched = {nearest_static(node.position.x, node.position.y) for node in nodes} - {None}
        false = [node for node in nodes if nearest_static(node.position.x, node.position.y) is None
                 and not mover_there(node.position.x, node.position.y)]
        if args.verbose:
            for node in false:
                d = float(np.min(np.hypot(route[:, 0] - node.position.x, route[:, 1] - node.position.y)))
                print(f"    false {name}: {node.id} {node.label!r} {node.attributes.get('labels')} seen {node.observations}x "
                      f"{node.first_seen:.1f}-{node.last_seen:.1f} s, {d:.1f} m from the route, {node.motion_state}")
        scored[name] = {"nodes": len(nodes), "matched": matched, "false": len(false),
                        "false_labels": Counter(node.label for node in false).most_common(6), "counts": dict(graph.counts)}
    by_id = {o.id: o for o in world.objects}
    for name in ("corridor", "velocity"):
        lost = scored["none"]["matched"] - scored[name]["matched"]
        scored[name]["lost"] = len(lost)
        if args.verbose:
            for object_id in sorted(lost):
                o = by_id[object_id]
                print(f"    lost {name}: {object_id} {o.label!r} at ({o.position[0]:.1f}, {o.position[1]:.1f})")
    for name, s in scored.items():
        print(f"  {name:<9} {s['nodes']} object nodes, {len(s['matched'])} of them world objects, {s['false']} false "
              f"{s['false_labels']}" + (f", {s['lost']} lost" if "lost" in s else "")
              + f"; removed as dynamic {s['counts'].get('objects_dynamic', 0)}, unseen {s['counts'].get('objects_unseen', 0)},"
                f" observations kept out {s['counts'].get('observations_dynamic', 0)}", flush=True)
    return {"distance_m": round(sim.path.length_m, 1), "ticks": n, **{
        f"{name}_{key}": scored[name][key] for name in scored for key in ("false", "lost", "nodes") if key in scored[name]}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.graph", description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="1000,10000,100000", help="object counts, comma-separated")
    parser.add_argument("--length", type=float, default=300.0, help="route length of the filter run, m")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--map", type=Path, default=None)
    parser.add_argument("--quick", action="store_true", help="sizes 1000,10000 and a 60 m route: a smoke run")
    parser.add_argument("--filters-only", action="store_true", help="only the corridor vs velocity run")
    parser.add_argument("--verbose", action="store_true", help="list every false node of the filter run")
    parser.add_argument("--child", choices=("scale", "scipy"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",") if s]
    if args.child:
        result = scale(sizes[0], args.seed) if args.child == "scale" else scipy_linkage(sizes[0], args.seed)
        print(json.dumps(result))
        return 0
    if args.quick:
        sizes, args.length = [s for s in sizes if s <= 10_000] or [1000], 60.0

    if args.filters_only:
        sizes = []
    print("scale: update time and memory against the number of objects", flush=True)
    per_size = {n: in_child("scale", n, args.seed) for n in sizes}
    reference = in_child("scipy", 10_000, args.seed) if 10_000 in sizes else None
    if reference:
        print(f"  reference: scipy average linkage of 10k positions {reference['linkage_s']} s, "
              f"peak RSS {reference['rss_mb']} MB ({reference['rss_mb_base']} MB before)", flush=True)
    print(f"filters: corridor vs velocity on the busy campus ({args.length:.0f} m; parked things stand 1-10 min)", flush=True)
    compared = filters(args, BUSY)
    print(f"filters: the same with restless parking ({RESTLESS.quasi_static} parked things "
          f"that stand {RESTLESS.quasi_static_dwell_s[0]:.0f}-{RESTLESS.quasi_static_dwell_s[1]:.0f} s)", flush=True)
    restless = filters(args, RESTLESS)

    result: dict[str, Any] = {}
    for n, r in per_size.items():
        tag = f"{n // 1000}k" if n >= 1000 else str(n)
        result[f"update_ms_{tag}"] = r["update_ms_p95"]
        result[f"update_ms_{tag}_p50"] = r["update_ms_p50"]
        result[f"rss_mb_{tag}"] = r["rss_mb"]
        result[f"rss_mb_{tag}_end"] = r["rss_mb_now"]
        result[f"rebuild_s_{tag}"] = r["rebuild_s"]
        result[f"commit_ms_{tag}"] = r["commit_ms_p50"]
    if "update_ms_10k" in result:
        result["update_10k_pass"] = result["update_ms_10k"] <= TARGET_UPDATE_MS_10K
    if reference:
        result["scipy_linkage_s_10k"] = reference["linkage_s"]
        result["scipy_linkage_rss_mb_10k"] = reference["rss_mb"]
    result.update({"corridor_false_nodes": compared["corridor_false"], "velocity_false_nodes": compared["velocity_false"],
                   "unfiltered_false_nodes": compared["none_false"], "corridor_lost_nodes": compared["corridor_lost"],
                   "velocity_lost_nodes": compared["velocity_lost"], "filter_run_m": compared["distance_m"],
                   "restless": {f"{k}_nodes": restless[k] for k in ("corridor_false", "velocity_false", "none_false",
                                                                    "corridor_lost", "velocity_lost")}})
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
