"""The controller in closed loop: solve time, barrier violations and infeasible solves over
1000 warm-started NMPC-CBF solves along a moving reference with 10 pedestrians about.

    python -m bench.control [--steps 1000] [--movers 10] [--solver fatrop|ipopt|both] [--seed 0]
                            [--scenarios 1] [--interpreted] [--verbose]

The reference is a winding path (a sine of 6 m amplitude and 60 m wavelength), 4 s of it at
1.2 m/s from the point level with the robot, stamped anew every step as the planner would; the plant is the simulator's unicycle (its speed and
acceleration limits). Ten pedestrians walk at constant velocity (0.8–1.5 m/s) across the path
ahead of the robot, each timed to cross, some time in the next 15 s, within 3 m of where the
robot will then be. Nobody gives way to the robot: a robot that has stopped for one person
can be walked into by the next; one that is left
behind or has crossed is sent ahead again. Every step the controller core (`services.control.core`,
no bus) gets the reference, the true pose and the pedestrians as mover tracks, and solves once.

* `solve_ms_p50`, `solve_ms_p95`, `solve_ms_max`: the NMPC's wall time per step (targets
  p95 ≤ 10 ms, max ≤ 20 ms), a retry included;
* `cbf_violations`: steps on which some pedestrian's barrier condition
  h(x_{k+1}) ≥ (1 − λ)·h(x_k) failed (by more than 1e-3 m²) along what really happened,
  `collisions`: steps ending inside a pedestrian's safety distance d_safe (by more than
  1e-3 m² of h), `contacts`: steps ending with the bodies touching (d_safe less the margin);
* `infeasible_count`: steps whose solve was not trusted (the command came from the fallback);
* `tracking_error_m_mean`: the distance, after each step, to where the reference put the robot
  for then (it grows while the robot waits for someone to pass).

With `--solver both`, each solver runs the same scenario and the last line holds the default
(fatrop) figures plus `ipopt_*`.

The last line of stdout is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import numpy as np

from services.control.core import Controller, ControllerConfig, footprint_discs
from services.control.mpc import MPCConfig
from services.sim.robot import RobotState, Unicycle
from shared.messages import (
    Box3D,
    EgoState,
    LocalTrajectory,
    MotionState,
    MoverTrack,
    MoverTracks,
    Pose,
    Vec3,
)

TARGET_P95_MS = 10.0
TARGET_MAX_MS = 20.0
SPEED = 1.2
DT = 0.1
AMPLITUDE, WAVELENGTH = 6.0, 60.0


def path_point(x: np.ndarray) -> np.ndarray:
    """(x, y, heading) of the winding path at x."""
    k = 2 * math.pi / WAVELENGTH
    x = np.asarray(x, float)
    y = AMPLITUDE * np.sin(k * x)
    heading = np.arctan2(AMPLITUDE * k * np.cos(k * x), 1.0)
    return np.stack([x, y, heading], axis=-1)


def reference(now: float, robot_x: float, seconds: float = 4.0) -> LocalTrajectory:
    """What the planner sends at `now`: the next seconds of the path at 1.2 m/s from the point
    level with the robot (as the planner's local path starts at the robot)."""
    times = np.arange(0.0, seconds, DT)
    x = np.empty(len(times))
    x[0] = robot_x
    k = 2 * math.pi / WAVELENGTH
    for i in range(1, len(times)):  # steps of SPEED * DT along the curve
        slope = AMPLITUDE * k * math.cos(k * x[i - 1])
        x[i] = x[i - 1] + SPEED * DT / math.hypot(1.0, slope)
    p = path_point(x)
    states = np.stack([p[:, 0], p[:, 1], np.zeros(len(p)), p[:, 2]], axis=1)
    return LocalTrajectory(stamp=now, goal_id="bench", states=states, times=times)


class Crowd:
    def __init__(self, n: int, rng: np.random.Generator) -> None:
        self.rng = rng
        self.people = np.zeros((n, 4))  # x, y, vx, vy
        for i in range(n):
            self.spawn(i, 0.0, first=True)

    def spawn(self, i: int, robot_x: float, first: bool = False) -> None:
        """Someone 3–5 m to a side of the path who will cross it, in the next 15 s, about
        where the robot will then be (within ±3 m): a crossing the controller may have to
        resolve. Nobody here gives way to the robot."""
        r = self.rng
        side = r.choice([-1.0, 1.0])
        speed = r.uniform(0.8, 1.5)
        angle = r.uniform(-0.5, 0.5)  # mostly across the path, some along it
        vx, vy = speed * math.sin(angle), -side * speed * math.cos(angle)
        lateral = r.uniform(3.0, 5.0)
        meet = lateral / abs(vy) + r.uniform(0.0, 15.0)
        x_cross = robot_x + SPEED * meet + r.uniform(-3.0, 3.0)
        x = x_cross - vx * meet
        walk = meet - lateral / abs(vy)  # it waits off the path (walking along it) until then
        path_y = AMPLITUDE * math.sin(2 * math.pi / WAVELENGTH * x_cross)
        y = path_y + side * lateral - vy * walk
        self.people[i] = (x, y, vx, vy)

    def step(self, robot_x: float) -> None:
        self.people[:, :2] += self.people[:, 2:] * DT
        for i, (x, y, _vx, vy) in enumerate(self.people):
            path_y = AMPLITUDE * math.sin(2 * math.pi / WAVELENGTH * x)
            crossed = (y - path_y) * np.sign(vy) > 6.0
            if x < robot_x - 3.0 or crossed:
                self.spawn(i, robot_x)

    def tracks(self, now: float) -> MoverTracks:
        tracks = []
        for i, (x, y, vx, vy) in enumerate(self.people):
            box = Box3D(center=Vec3(x=x, y=y, z=0.85), size=Vec3(x=0.6, y=0.6, z=1.7))
            tracks.append(MoverTrack(track_id=i, label="person", box=box, velocity=Vec3(x=vx, y=vy),
                                     motion_state=MotionState.DYNAMIC))
        return MoverTracks(stamp=now, tracks=tracks)


def run(solver: str, args: argparse.Namespace, seed: int | None = None) -> dict[str, Any]:
    t = time.perf_counter()
    config = ControllerConfig(mpc=MPCConfig(solver=solver, compile="off" if args.interpreted else "wait"))
    controller = Controller(config)
    print(f"{solver}: built in {time.perf_counter() - t:.2f} s, "
          f"{'compiled' if controller.mpc.compiled else 'interpreted'}", flush=True)
    seed = args.seed if seed is None else seed
    crowd = Crowd(args.movers, np.random.default_rng(seed))
    body = Unicycle()
    state = RobotState(x=0.0, y=0.0, yaw=float(path_point(np.array(0.0))[2]))
    lam = config.mpc.cbf_lambda
    d_safe = config.robot_radius_m + footprint_discs((0, 0), (0.6, 0.6), 0.0)[0][2] + config.safety_margin_m
    solve_ms, errors = [], []
    violations = collisions = contacts = untrusted = 0
    touch = config.robot_radius_m + footprint_discs((0, 0), (0.6, 0.6), 0.0)[0][2]  # the bodies meet
    reasons: dict[str, int] = {}
    closest = math.inf
    for n in range(args.steps):
        now = n * DT
        trajectory = reference(now, state.x)
        controller.on_trajectory(trajectory)
        controller.on_ego(EgoState(stamp=now, pose=Pose(x=state.x, y=state.y, yaw=state.yaw)))
        controller.on_movers(crowd.tracks(now))
        out = controller.step(now)
        solution = out.state.solution
        if solution is not None:
            solve_ms.append(solution.solve_ms)
            untrusted += not solution.ok
        reason = out.command.reason.split(":")[0]
        reasons[reason] = reasons.get(reason, 0) + 1
        before = np.array([state.x, state.y])
        state = body.step(state, out.command.linear, out.command.angular, DT)
        after = np.array([state.x, state.y])
        h0 = np.sum((before - crowd.people[:, :2]) ** 2, axis=1) - d_safe**2
        crowd.people[:, :2] += crowd.people[:, 2:] * DT  # where they really are after the step
        h1 = np.sum((after - crowd.people[:, :2]) ** 2, axis=1) - d_safe**2
        crowd.people[:, :2] -= crowd.people[:, 2:] * DT
        broke = bool(np.any(h1 < (1 - lam) * h0 - 1e-3))
        if broke and args.verbose:
            who = int(np.argmin(h1 - (1 - lam) * h0))
            print(f"  step {n}: barrier broken by {out.command.reason!r}; pedestrian {np.round(crowd.people[who], 2)} at "
                  f"{math.sqrt(max(h1[who] + d_safe**2, 0.0)):.2f} m; robot ({state.x:.2f}, {state.y:.2f}, {state.yaw:.2f}) "
                  f"v {state.v:.2f}", flush=True)
        violations += broke
        collisions += bool(np.any(h1 < -1e-3))
        contacts += bool(np.any(np.sum((after - crowd.people[:, :2]) ** 2, axis=1) < touch**2))
        closest = min(closest, float(np.sqrt(np.min(h1 + d_safe**2))))
        crowd.step(state.x)
        target = trajectory.states[1, :2]
        errors.append(math.hypot(state.x - target[0], state.y - target[1]))
        if (n + 1) % 250 == 0:
            print(f"  {n + 1} steps, x = {state.x:.0f} m, solve p50 {np.median(solve_ms):.2f} ms, "
                  f"{violations} violations, {untrusted} untrusted", flush=True)
    p = np.percentile(solve_ms, [50, 95]) if solve_ms else [math.nan, math.nan]
    result = {"solve_ms_p50": round(float(p[0]), 3), "solve_ms_p95": round(float(p[1]), 3),
              "solve_ms_max": round(float(max(solve_ms)), 3) if solve_ms else None,
              "cbf_violations": violations, "collisions": collisions, "contacts": contacts, "infeasible_count": untrusted,
              "closest_m": round(closest, 3), "d_safe_m": round(d_safe, 3),
              "tracking_error_m_mean": round(float(np.mean(errors)), 3), "distance_m": round(state.x, 1),
              "solves": len(solve_ms), "_solve_ms": solve_ms}
    print(f"{solver}, seed {seed}: solve p50 {result['solve_ms_p50']} ms, p95 {result['solve_ms_p95']} ms (target <= "
          f"{TARGET_P95_MS:.0f}), max {result['solve_ms_max']} ms (target <= {TARGET_MAX_MS:.0f}); barrier "
          f"violations {violations}, collisions {collisions}, contacts {contacts}, closest {closest:.2f} m (d_safe {d_safe:.2f}); "
          f"untrusted solves {untrusted}; tracking error mean {result['tracking_error_m_mean']} m; {reasons}",
          flush=True)
    return result


def combine(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Several scenarios' figures as one: percentiles over all their solves, counts summed."""
    if len(runs) == 1:
        return {k: v for k, v in runs[0].items() if not k.startswith("_")}
    solve_ms = [ms for r in runs for ms in r["_solve_ms"]]
    p = np.percentile(solve_ms, [50, 95])
    pooled = {"solve_ms_p50": round(float(p[0]), 3), "solve_ms_p95": round(float(p[1]), 3),
              "solve_ms_max": round(float(max(solve_ms)), 3), "closest_m": min(r["closest_m"] for r in runs),
              "d_safe_m": runs[0]["d_safe_m"], "scenarios": len(runs),
              "tracking_error_m_mean": round(float(np.mean([r["tracking_error_m_mean"] for r in runs])), 3)}
    for key in ("cbf_violations", "collisions", "contacts", "infeasible_count", "solves"):
        pooled[key] = sum(r[key] for r in runs)
    pooled["distance_m"] = round(sum(r["distance_m"] for r in runs), 1)
    print(f"pooled over {len(runs)} scenarios: solve p50 {pooled['solve_ms_p50']} ms, p95 {pooled['solve_ms_p95']} ms, "
          f"max {pooled['solve_ms_max']} ms; violations {pooled['cbf_violations']}, collisions {pooled['collisions']}, "
          f"contacts {pooled['contacts']}, untrusted {pooled['infeasible_count']} of {pooled['solves']}", flush=True)
    return pooled


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.control", description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--movers", type=int, default=10)
    parser.add_argument("--solver", choices=("fatrop", "ipopt", "both"), default="both")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenarios", type=int, default=1,
                        help="run seeds seed .. seed + scenarios - 1 (each --steps long) and pool them")
    parser.add_argument("--interpreted", action="store_true",
                        help="CasADi's interpreted functions instead of the compiled library (the service's first minute)")
    parser.add_argument("--verbose", action="store_true", help="print every step that breaks a barrier")
    args = parser.parse_args(argv)
    solvers = ("fatrop", "ipopt") if args.solver == "both" else (args.solver,)
    seeds = range(args.seed, args.seed + args.scenarios)
    results = {solver: combine([run(solver, args, seed) for seed in seeds]) for solver in solvers}
    main_result = results[solvers[0]]
    out = {**main_result, "solver": solvers[0],
           "solve_p95_pass": main_result["solve_ms_p95"] <= TARGET_P95_MS,
           "solve_max_pass": main_result["solve_ms_max"] is not None and main_result["solve_ms_max"] <= TARGET_MAX_MS}
    for solver in solvers[1:]:
        out.update({f"{solver}_{k}": v for k, v in results[solver].items()})
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
