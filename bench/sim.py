# ruff: noqa: I001  (services.sim is imported before numpy on purpose)
"""The simulation step (services.sim.core.Simulation) on the default Helsinki world.

    python -m bench.sim [--ticks N] [--warmup N] [--seed S] [--quick]

Loads the default world (central Helsinki, with synthetic objects from the seed), builds a
`Simulation` with the default `SimulationConfig`, then steps it while a small pure-pursuit
driver takes the robot along the walking network: a route by `walk_network.shortest_path` to a
node about 150 m away, v = 1.2 m/s, omega from the heading error to a point 3 m ahead on the
route (clamped to ±1.2 rad/s), a new route on arrival. So the LiDAR and the camera see
changing street views, not one frozen one. Timings are the step's own `timings_ms` (agents,
lidar, camera, tick); "rest" is tick − agents − lidar − camera (robot motion, contacts, GNSS,
IMU, odometry). Routing is outside the timed step. The last line of stdout is a JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import services.sim  # noqa: F401  (first: the services' thread settings precede numpy)
import numpy as np

V_CRUISE = 1.2  # m/s
OMEGA_MAX = 1.2  # rad/s, the driver's clamp
LOOKAHEAD_M = 3.0
ARRIVE_M = 1.5  # within this of the route's end: arrived, re-route
GOAL_M = 150.0  # along the network
GOAL_TOLERANCE_M = 30.0  # goals are drawn from nodes GOAL_M ± this away
TARGET_TICK_P95_MS = 20.0
COMPONENTS = ("agents_ms", "lidar_ms", "camera_ms", "rest_ms", "tick_ms")


class BenchError(RuntimeError):
    pass


# --- the driver ----------------------------------------------------------------------------


def wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


class Route:
    """A polyline with arc lengths; tracks how far along it the robot has got (monotonic, so
    the look-ahead point never jumps back to an earlier, nearby stretch)."""

    def __init__(self, points: list[tuple[float, float]], goal: Any, length_m: float) -> None:
        self.xy = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        seg = np.diff(self.xy, axis=0)
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self.s = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length = float(self.s[-1])
        self.goal = goal
        self.network_length_m = length_m
        self.progress = 0.0
        self.off_route_m = 0.0  # the robot's distance from the route at the last advance()

    def point_at(self, s: float) -> tuple[float, float]:
        if len(self.xy) == 1 or s >= self.length:
            return float(self.xy[-1, 0]), float(self.xy[-1, 1])
        s = max(0.0, s)
        i = int(np.searchsorted(self.s, s, side="right")) - 1
        i = min(max(i, 0), len(self.seg_len) - 1)
        f = (s - self.s[i]) / self.seg_len[i] if self.seg_len[i] > 0 else 0.0
        p = self.xy[i] + f * (self.xy[i + 1] - self.xy[i])
        return float(p[0]), float(p[1])

    def advance(self, x: float, y: float, window_m: float = 10.0) -> None:
        """Project (x, y) onto the segments within `window_m` ahead of the current progress."""
        if len(self.xy) < 2:
            self.progress = self.length
            return
        lo = max(0, int(np.searchsorted(self.s, self.progress, side="right")) - 1)
        hi = int(np.searchsorted(self.s, self.progress + window_m, side="right"))
        hi = min(max(hi, lo + 1), len(self.seg_len))
        a, b, length = self.xy[lo:hi], self.xy[lo + 1 : hi + 1], self.seg_len[lo:hi]
        d = b - a
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.clip(((x - a[:, 0]) * d[:, 0] + (y - a[:, 1]) * d[:, 1]) / (length**2), 0, 1)
        t = np.nan_to_num(t)
        px, py = a[:, 0] + t * d[:, 0], a[:, 1] + t * d[:, 1]
        gap = np.hypot(px - x, py - y)
        k = int(np.argmin(gap))
        self.off_route_m = float(gap[k])
        self.progress = max(self.progress, float(self.s[lo + k] + t[k] * length[k]))

    def remaining_to_end(self, x: float, y: float) -> float:
        ex, ey = self.xy[-1]
        return math.hypot(float(ex) - x, float(ey) - y)


class Driver:
    """Picks routes on the walking network and steers along them by pure pursuit."""

    def __init__(self, world: Any, rng: np.random.Generator) -> None:
        import networkx as nx

        self._nx = nx
        self.network = world.walk_network
        self.rng = rng
        self.route: Route | None = None
        self.routes = 0
        self.routed_m = 0.0
        self.arrivals = 0
        self.plan_ms: list[float] = []
        self.off_route_m: list[float] = []

    def plan(self, x: float, y: float) -> Route:
        t0 = time.perf_counter()
        nx = self._nx
        start = self.network.nearest_node(x, y)
        dist = nx.single_source_dijkstra_path_length(
            self.network.graph, start, cutoff=GOAL_M + GOAL_TOLERANCE_M, weight="length_m"
        )
        near = [n for n, d in dist.items() if abs(d - GOAL_M) <= GOAL_TOLERANCE_M]
        if not near:  # a small component: the farthest node it has
            far = max(dist, key=dist.get)
            if far == start:
                raise BenchError(f"the robot's node {start!r} has no neighbours to drive to")
            near = [far]
        # sorted so that a seed picks the same goal whatever the dict's order
        near.sort(key=lambda n: (dist[n], str(n)))
        goal = near[int(self.rng.integers(len(near)))]
        points, length = self.network.shortest_path((x, y), goal)
        route = Route(points, goal, length)
        self.route = route
        self.routes += 1
        self.routed_m += route.length
        self.plan_ms.append((time.perf_counter() - t0) * 1e3)
        return route

    def command(self, x: float, y: float, yaw: float) -> tuple[float, float]:
        route = self.route
        if route is None:
            route = self.plan(x, y)
        route.advance(x, y)
        self.off_route_m.append(route.off_route_m)
        if route.progress >= route.length - 0.5 and route.remaining_to_end(x, y) <= ARRIVE_M:
            self.arrivals += 1
            route = self.plan(x, y)
            route.advance(x, y)
        tx, ty = route.point_at(route.progress + LOOKAHEAD_M)
        alpha = wrap(math.atan2(ty - y, tx - x) - yaw)
        lookahead = max(math.hypot(tx - x, ty - y), 0.5)
        if abs(alpha) > math.pi / 2:  # the point is behind: turn as hard as allowed
            omega = math.copysign(OMEGA_MAX, alpha)
        else:  # pure pursuit: curvature 2 sin(alpha) / L
            omega = 2.0 * V_CRUISE * math.sin(alpha) / lookahead
        return V_CRUISE, max(-OMEGA_MAX, min(OMEGA_MAX, omega))


# --- statistics ----------------------------------------------------------------------------


def stats(values: list[float]) -> dict[str, float]:
    if not values:
        return {"p50": math.nan, "p95": math.nan, "mean": math.nan, "max": math.nan, "n": 0}
    a = np.asarray(values, dtype=np.float64)
    return {
        "p50": float(np.percentile(a, 50)),
        "p95": float(np.percentile(a, 95)),
        "mean": float(a.mean()),
        "max": float(a.max()),
        "n": len(a),
    }


def r(value: float, digits: int = 3) -> float | None:
    return None if not math.isfinite(value) else round(value, digits)


def component_table(samples: dict[str, list[float]]) -> list[str]:
    tick_mean = stats(samples["tick_ms"])["mean"]
    lines = [
        f"  {'component':10s} {'p50':>8s} {'p95':>8s} {'mean':>8s} {'max':>8s}  share of mean tick"
    ]
    for name in COMPONENTS:
        s = stats(samples[name])
        share = s["mean"] / tick_mean * 100 if tick_mean > 0 else math.nan
        lines.append(
            f"  {name[:-3]:10s} {s['p50']:8.2f} {s['p95']:8.2f} {s['mean']:8.2f} {s['max']:8.2f}"
            f"  {share:5.1f} %  (ms, {s['n']} samples)"
        )
    return lines


# --- the run -------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> dict[str, Any]:
    from services.sim.core import Simulation, SimulationConfig
    from shared.world.load import load_world

    t0 = time.perf_counter()
    world = load_world(None, args.seed)
    load_s = time.perf_counter() - t0
    print(
        f"world: {Path(world.source).name if world.source else 'default map'}: {len(world.buildings)} buildings, "
        f"{len(world.objects)} objects, walking network {len(world.walk_network)} nodes "
        f"({world.walk_network.total_length_m / 1000:.1f} km), road network "
        f"{len(world.road_network)} nodes; loaded in {load_s:.2f} s",
        flush=True,
    )

    t0 = time.perf_counter()
    sim = Simulation(world, SimulationConfig(), args.seed)
    build_s = time.perf_counter() - t0
    c = sim.config
    outdoor = sum(1 for o in world.objects if not o.indoor)
    print(
        f"simulation: {len(sim.crowd.agents)} agents, {outdoor} outdoor objects in the scene, "
        f"lidar {c.lidar.channels}x{c.lidar.horizontal} rays, camera {c.camera.width}x"
        f"{c.camera.height} every {c.camera_every} tick(s), dt {c.dt:g} s; built in {build_s:.2f} s",
        flush=True,
    )

    driver = Driver(world, np.random.default_rng(args.seed))
    route = driver.plan(sim.state.x, sim.state.y)
    print(
        f"route 1: {route.length:.0f} m from ({sim.state.x:.1f}, {sim.state.y:.1f}) to node "
        f"{route.goal!r}",
        flush=True,
    )

    samples: dict[str, list[float]] = {name: [] for name in COMPONENTS}
    call_ms: list[float] = []
    points: list[int] = []
    detections: list[int] = []
    total = args.warmup + args.ticks
    every = max(1, args.ticks // 6)
    started = time.perf_counter()
    for i in range(total):
        s = sim.state
        v, omega = driver.command(s.x, s.y, s.yaw)
        t = time.perf_counter()
        out = sim.step(v, omega)
        call = (time.perf_counter() - t) * 1e3
        if i < args.warmup:
            if i == args.warmup - 1:
                print(f"warm-up: {args.warmup} ticks done", flush=True)
            continue
        tm = out.timings_ms
        camera = tm.get("camera_ms", 0.0)
        for name in ("agents_ms", "lidar_ms", "tick_ms"):
            samples[name].append(tm[name])
        if "camera_ms" in tm:
            samples["camera_ms"].append(camera)
        samples["rest_ms"].append(tm["tick_ms"] - tm["agents_ms"] - tm["lidar_ms"] - camera)
        call_ms.append(call)
        points.append(len(out.messages["lidar"].points))
        if "camera_detections" in out.messages:
            detections.append(len(out.messages["camera_detections"].detections))
        n = i - args.warmup + 1
        if n % every == 0 or n == args.ticks:
            recent = stats(samples["tick_ms"][-every:])
            print(
                f"tick {n:5d}/{args.ticks}: last {every} ticks p50 {recent['p50']:6.2f} ms, "
                f"p95 {recent['p95']:6.2f} ms; robot ({s.x:7.1f}, {s.y:7.1f}) v {s.v:.2f} m/s; "
                f"route {driver.routes} at {driver.route.progress:.0f}/{driver.route.length:.0f} m; "
                f"{points[-1]} points, {detections[-1] if detections else 0} detections; "
                f"contacts {sim.contacts.count}",
                flush=True,
            )
    loop_s = time.perf_counter() - started

    tick = stats(samples["tick_ms"])
    agents, lidar, camera, rest = (
        stats(samples[k]) for k in ("agents_ms", "lidar_ms", "camera_ms", "rest_ms")
    )
    call = stats(call_ms)
    print(f"per component over {args.ticks} ticks (after {args.warmup} warm-up):", flush=True)
    for line in component_table(samples):
        print(line, flush=True)
    print(
        f"  the whole step() call (with the ground-truth messages built after tick_ms): "
        f"p50 {call['p50']:.2f} ms, p95 {call['p95']:.2f} ms",
        flush=True,
    )
    dominant = max(
        ("agents_ms", "lidar_ms", "camera_ms", "rest_ms"), key=lambda k: stats(samples[k])["mean"]
    )
    print(
        f"driven {sim.path.length_m:.0f} m in {driver.routes} route(s), {driver.arrivals} arrival(s); "
        f"routing p50 {stats(driver.plan_ms)['p50']:.1f} ms (not in the step); "
        f"off the route p95 {stats(driver.off_route_m)['p95']:.2f} m, max "
        f"{stats(driver.off_route_m)['max']:.2f} m; "
        f"{sim.contacts.count} contact(s); {total} ticks in {loop_s:.1f} s; "
        f"largest component: {dominant[:-3]}",
        flush=True,
    )
    passed = tick["p95"] <= TARGET_TICK_P95_MS
    print(
        f"{'PASS' if passed else 'FAIL'} tick p95 {tick['p95']:.2f} ms (target <= {TARGET_TICK_P95_MS:g} ms)",
        flush=True,
    )
    pts = stats([float(p) for p in points])
    det = stats([float(d) for d in detections])
    return {
        "tick_ms_p50": r(tick["p50"]),
        "tick_ms_p95": r(tick["p95"]),
        "tick_ms_mean": r(tick["mean"]),
        "tick_ms_max": r(tick["max"]),
        "agents_ms_p50": r(agents["p50"]),
        "agents_ms_p95": r(agents["p95"]),
        "lidar_ms_p50": r(lidar["p50"]),
        "lidar_ms_p95": r(lidar["p95"]),
        "camera_ms_p50": r(camera["p50"]),
        "camera_ms_p95": r(camera["p95"]),
        "rest_ms_p50": r(rest["p50"]),
        "rest_ms_p95": r(rest["p95"]),
        "step_call_ms_p50": r(call["p50"]),
        "step_call_ms_p95": r(call["p95"]),
        "dominant_component": dominant[:-3],
        "ticks": args.ticks,
        "warmup": args.warmup,
        "seed": args.seed,
        "camera_frames": camera["n"],
        "points_per_scan_mean": r(pts["mean"], 1),
        "detections_per_frame_mean": r(det["mean"], 2),
        "contacts": sim.contacts.count,
        "driven_m": r(sim.path.length_m, 1),
        "routes": driver.routes,
        "arrivals": driver.arrivals,
        "off_route_m_max": r(stats(driver.off_route_m)["max"], 2),
        "buildings": len(world.buildings),
        "objects": len(world.objects),
        "agents": len(sim.crowd.agents),
        "load_s": r(load_s),
        "build_s": r(build_s),
        "target_tick_ms_p95": TARGET_TICK_P95_MS,
        "tick_p95_pass": passed,
    }


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m bench.sim", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--ticks", type=int, default=300, help="measured ticks (default 300)")
    parser.add_argument(
        "--warmup", type=int, default=20, help="warm-up ticks, not measured (default 20)"
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="world, crowd, sensor and route seed (default 0)"
    )
    parser.add_argument("--quick", action="store_true", help="a smoke run: 60 measured ticks")
    args = parser.parse_args(argv)
    if args.quick:
        args.ticks = 60
    if args.ticks < 1 or args.warmup < 0:
        parser.error("--ticks must be at least 1 and --warmup at least 0")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    started = time.monotonic()
    print(
        f"bench.sim: default world (Helsinki), seed {args.seed}; {args.ticks} ticks after "
        f"{args.warmup} warm-up, driving the walking network at {V_CRUISE} m/s",
        flush=True,
    )
    try:
        result = run(args)
    except Exception as exc:
        traceback.print_exc()
        print(f"ERROR: {exc}", file=sys.stderr, flush=True)
        print(json.dumps({"error": f"{type(exc).__name__}: {exc}".splitlines()[0]}), flush=True)
        return 1
    print(f"done in {time.monotonic() - started:.1f} s", flush=True)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
