"""A test driver for the simulated robot: long routes along the walk network and a pure-pursuit
follower that steers from the TRUE pose. For benchmarks and tests of the parts that do not
drive (perception, the graph) — never a substitute for the planner and controller, which see
only what the robot's sensors give them.

    route = long_route(sim.world.walk_network.largest_component(), (x, y), 500.0, rng)
    for out in follow(sim, route, speed=1.3):   # StepOutputs until the route's end
        ...
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import networkx as nx
import numpy as np

from services.sim.core import Simulation, StepOutput
from services.sim.robot import RobotState
from shared.angles import wrap_angle
from shared.world.model import WalkNetwork


def long_route(network: WalkNetwork, start_xy: tuple[float, float], length_m: float, rng: np.random.Generator,
               min_leg_m: float = 60.0) -> np.ndarray:
    """(N, 2) polyline of `length_m` (less if the network is smaller), chaining shortest paths
    to random nodes at least `min_leg_m` away, starting at the network node nearest `start_xy`."""
    nodes = list(network.graph.nodes)
    here = network.nearest_node(*start_xy)
    points: list[tuple[float, float]] = [network.node_xy(here)]
    total = 0.0
    for _ in range(200):
        if total >= length_m:
            break
        hx, hy = network.node_xy(here)
        far = [n for n in nodes if math.hypot(network.node_xy(n)[0] - hx, network.node_xy(n)[1] - hy) >= min_leg_m]
        if not far:
            break
        target = far[int(rng.integers(len(far)))]
        try:
            leg, length = network.shortest_path(here, target)
        except nx.NetworkXNoPath:
            continue
        points.extend(tuple(p) for p in leg[1:])
        total += length
        here = target
    route = np.asarray(points, dtype=np.float64)
    keep = np.r_[True, np.hypot(*np.diff(route, axis=0).T) > 1e-6]  # no repeated vertices
    return truncate(route[keep], length_m)


def truncate(route: np.ndarray, length_m: float) -> np.ndarray:
    """The first `length_m` of a polyline."""
    cum = np.r_[0.0, np.cumsum(np.hypot(*np.diff(route, axis=0).T))]
    if cum[-1] <= length_m:
        return route
    i = int(np.searchsorted(cum, length_m, side="right"))  # route[i] is past the cut
    t = (length_m - cum[i - 1]) / (cum[i] - cum[i - 1])
    return np.vstack([route[:i], route[i - 1] + t * (route[i] - route[i - 1])])


def route_length(route: np.ndarray) -> float:
    return float(np.hypot(*np.diff(route, axis=0).T).sum()) if len(route) > 1 else 0.0


def start_state(route: np.ndarray) -> RobotState:
    """At the route's first vertex, facing along it."""
    route = np.asarray(route, dtype=np.float64)
    (x0, y0), (x1, y1) = route[0], route[1]
    return RobotState(float(x0), float(y0), math.atan2(y1 - y0, x1 - x0), 0.0, 0.0)


def follow(sim: Simulation, route: np.ndarray, speed: float = 1.3, lookahead_m: float = 2.5,
           goal_tolerance_m: float = 1.0, max_steps: int | None = None) -> Iterator[StepOutput]:
    """Step the simulation along `route` ((N, 2) or a list of points) with pure pursuit;
    yields each step's output.

    The route is driven to every corner: progress along it advances only a little per step
    and never past a sharp turn (over 90°) the robot has not reached, and the pursued point
    stops at that turn. An out-and-back stub (the exploration's detour to a target) is so
    driven to its tip instead of being cut short where its two legs are close."""
    route = np.asarray(route, dtype=np.float64)
    seg = np.diff(route, axis=0)
    seg_len = np.hypot(*seg.T)
    cum = np.r_[0.0, np.cumsum(seg_len)]
    total = cum[-1]
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    turn = np.abs(np.angle(np.exp(1j * np.diff(heading)))) if len(seg) > 1 else np.zeros(0)
    sharp = np.r_[cum[1:-1][turn > math.pi / 2], total]  # route positions of the sharp turns, and the end
    reached_m = 0.5  # a sharp turn within this of the progress is reached
    progress = 0.0
    steps = stuck_since = 0
    stuck_s = 10.0
    limit = max_steps if max_steps is not None else int(4 * total / max(speed, 0.1) / sim.config.dt) + 100
    while steps < limit:
        s = sim.state
        corner = float(sharp[np.searchsorted(sharp, progress + reached_m)]) if progress + reached_m < total else total
        # progress: the closest point on the route a little ahead of the last, short of the corner
        # (from the segment it is on: the other leg of a stub lies on top of this one)
        ahead = min(progress + 2.0, corner)
        current = min(int(np.searchsorted(cum, progress, side="right")) - 1, len(seg) - 1)
        window = (np.arange(len(seg)) >= current) & (cum[:-1] <= ahead)
        best, best_d = progress, math.inf
        for i in np.flatnonzero(window):
            t = np.clip(np.dot([s.x - route[i, 0], s.y - route[i, 1]], seg[i]) / max(seg_len[i] ** 2, 1e-12), 0.0, 1.0)
            px, py = route[i] + t * seg[i]
            d = math.hypot(s.x - px, s.y - py)
            if d < best_d:
                best, best_d = min(cum[i] + t * seg_len[i], ahead), d
        if best > progress + 0.1:
            stuck_since = steps
        elif (steps - stuck_since) * sim.config.dt > stuck_s and corner < total:
            best, stuck_since = corner, steps  # a corner it cannot get to (someone stands there): go on
        progress = max(progress, best)
        if total - progress <= goal_tolerance_m:
            return
        target_s = min(progress + lookahead_m, corner)
        i = min(int(np.searchsorted(cum, target_s, side="right")) - 1, len(seg) - 1)
        tx, ty = route[i] + seg[i] * ((target_s - cum[i]) / max(seg_len[i], 1e-12))
        alpha = wrap_angle(math.atan2(ty - s.y, tx - s.x) - s.yaw)
        if abs(alpha) > math.pi / 2:  # the route doubles back: turn on the spot
            v, omega = 0.0, math.copysign(1.0, alpha)
        else:
            v = speed * max(0.2, math.cos(alpha))
            # the arc through the pursued point: by its own distance, which is less than the
            # look-ahead near a corner (by the look-ahead, the robot would circle the corner)
            omega = 2.0 * v * math.sin(alpha) / max(math.hypot(tx - s.x, ty - s.y), 0.3)
        steps += 1
        yield sim.step(v, omega)
