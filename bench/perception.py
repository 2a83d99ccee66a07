# ruff: noqa: I001  (services.sim is imported before numpy on purpose)
"""Perception on simulator data: time per stage and frame, objects, movers and ego-motion
against the truth.

    python -m bench.perception [--length 500] [--seed 0] [--map FILE] [--quick]

The default world (central Helsinki, synthetic objects, and a busy crowd: 300 people, 40 cars,
60 parked cars, carts and scooters) is driven by the simulator's autopilot along a `--length`
metre route of the walk network, and the perception core (`services.perception.pipeline`,
no bus) is fed every sensor message in the order a tick produces them (GNSS, IMU, wheel
odometry, the sweep, the camera's detections).

Run 1, all sensors:
* **frame time**: the sweep (LiDAR odometry, clustering, mover tracking) plus the camera
  frame (ByteTrack, projection, boxes) of one tick, wall clock; per stage too;
* **objects**: each observation is traced to the object behind it (the simulator's
  detector truth, by the majority over the 2D track's frames); per static object seen for at
  least 1 s, the error of the median of its observed positions; `object_error_m_p90` and the
  share within 1.0 m; the share of observation labels that are paraphrases of the truth;
* **movers**: confirmed tracks matched to the true agents within 1 m (Hungarian) each sweep;
  the motion state scored as moving (dynamic) vs not moving (static or quasi-static) for
  pedestrians, vehicles and parked cars, `mover_state_f1` the macro F1 over those two
  classes; the velocity error of matched moving agents;
* **ego**: position error against the truth with RTK GNSS, p95.
Run 2, the same route with GNSS cut 5 s after the start: the drift of the ego estimate at the
route's end as a percent of the distance driven, with and without LiDAR odometry, and with each
increment fused a tick late against the pose marked at its sweep (as the service does).
`--wait-for-odometry` makes run 1 wait for each sweep's registration (`odometry_late` off).

The last line of stdout is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import services.sim  # noqa: F401  (first: the services' thread settings precede numpy)
import numpy as np
from scipy.optimize import linear_sum_assignment

from services.perception.config import PerceptionOptions
from services.perception.ego import EgoEstimator
from services.perception.lidar_odometry import LidarOdometry
from services.perception.pipeline import Perception
from services.sim.agents import CrowdConfig
from services.sim.autopilot import follow, long_route, route_length, start_state
from services.sim.core import Simulation, SimulationConfig
from shared.world import load_world
from shared.world.labels import CATEGORIES
from shared.messages import MotionState, MoverTracks, ObjectObservations

TARGET_FRAME_P95_MS = 33.0
GNSS_CUT_S = 5.0
BUSY = CrowdConfig(pedestrians=300, vehicles=40, quasi_static=60)
CLASSES = {"person": "pedestrians", "car": "vehicles", "parked car": "parked cars"}


def pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if values else None


def setup(args: argparse.Namespace) -> tuple[Any, np.ndarray]:
    t = time.perf_counter()
    world = load_world(args.map, seed=args.seed)
    walk = world.walk_network.largest_component()
    route = long_route(walk, (0.0, 0.0), args.length, np.random.default_rng(args.seed))
    print(f"world {world.source or 'default'}: {len(world.objects)} objects; route {route_length(route):.0f} m "
          f"(built in {time.perf_counter() - t:.1f} s)", flush=True)
    return world, route


def feed_ego(perception_or_ego: Any, messages: dict[str, Any], gnss: bool) -> None:
    """The tick's GNSS, IMU and odometry, in that order, to a Perception or an EgoEstimator."""
    if isinstance(perception_or_ego, Perception):
        if gnss and "gnss" in messages:
            perception_or_ego.on_gnss(messages["gnss"])
        perception_or_ego.on_imu(messages["imu"])
        perception_or_ego.on_odometry(messages["wheel_odometry"])
    else:
        if gnss and "gnss" in messages:
            perception_or_ego.update_gnss(messages["gnss"])
        perception_or_ego.update_imu(messages["imu"])
        perception_or_ego.update_odometry(messages["wheel_odometry"])


# --- run 1 ----------------------------------------------------------------------------------


def coarse(state: MotionState) -> str | None:
    if state is MotionState.DYNAMIC:
        return "moving"
    if state in (MotionState.STATIC, MotionState.QUASI_STATIC):
        return "still"
    return None


def counts(pairs: list[tuple[str, str]], cls: str) -> tuple[int, int, int]:
    tp = sum(1 for t, p in pairs if t == cls and p == cls)
    fp = sum(1 for t, p in pairs if t != cls and p == cls)
    fn = sum(1 for t, p in pairs if t == cls and p != cls)
    return tp, fp, fn


def f1(pairs: list[tuple[str, str]], cls: str) -> float | None:
    """F1 of one state; None when it neither occurs nor is predicted."""
    tp, fp, fn = counts(pairs, cls)
    return 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else None


def macro_f1(pairs: list[tuple[str, str]]) -> float | None:
    scores = [f for f in (f1(pairs, "moving"), f1(pairs, "still")) if f is not None]
    return round(sum(scores) / len(scores), 3) if scores else None


def precision_recall(pairs: list[tuple[str, str]], cls: str) -> str:
    tp, fp, fn = counts(pairs, cls)
    p = f"{tp / (tp + fp):.3f}" if tp + fp else "-"
    r = f"{tp / (tp + fn):.3f}" if tp + fn else "-"
    return f"{cls}: precision {p}, recall {r} ({tp + fn} true)"


def run_all_sensors(world: Any, route: np.ndarray, args: argparse.Namespace) -> dict[str, Any]:
    sim = Simulation(world, SimulationConfig(crowd=BUSY), seed=args.seed, start=start_state(route))
    options = PerceptionOptions(odometry_late=not args.wait_for_odometry)
    perception = Perception(options, world.frame, sim.config.lidar.T_base_lidar, timer=time.perf_counter)
    perception.on_camera_info(sim.camera.info())
    truth_objects = {("object", o.id): o for o in world.objects}

    frame_ms: list[float] = []
    stages: dict[str, list[float]] = defaultdict(list)
    ego_errors: list[float] = []
    track_votes: dict[int, Counter] = defaultdict(Counter)  # 2D track id → instance keys behind it
    observations: list[tuple[float, int, float, float, str]] = []  # stamp, track, x, y, label
    state_pairs: dict[str, list[tuple[str, str]]] = defaultdict(list)
    velocity_errors: list[float] = []
    started = time.perf_counter()
    for n, out in enumerate(follow(sim, route, speed=1.3), start=1):
        m = out.messages
        feed_ego(perception, m, gnss=True)
        t = time.perf_counter()
        produced = perception.on_cloud(m["lidar"])
        cloud_stages = dict(perception.stage_ms)
        if "camera_detections" in m:
            produced += perception.on_detections(m["camera_detections"])
            tracked = perception.last_tracked_frame
            for det, truth in zip(tracked.detections, out.detection_truth, strict=True):
                if det.track_id is not None and truth.instance_id is not None:
                    track_votes[det.track_id][sim.scene.instance(truth.instance_id).key] += 1
        frame_ms.append((time.perf_counter() - t) * 1e3)
        for stage, ms in {**perception.stage_ms, **cloud_stages}.items():
            stages[stage].append(ms)

        if (ego := perception.ego_state(out.stamp)) is not None:
            ego_errors.append(math.hypot(ego.pose.x - out.truth_robot.pose.x, ego.pose.y - out.truth_robot.pose.y))
        for message in produced:
            if isinstance(message, ObjectObservations):
                observations += [(message.stamp, o.track_id, o.position.x, o.position.y, o.label) for o in message.observations]
            elif isinstance(message, MoverTracks):
                score_movers(message, out.truth_agents, state_pairs, velocity_errors)
        if n % 500 == 0:
            print(f"  {n} ticks, {sim.path.length_m:.0f} m, frame p50 {np.median(frame_ms):.1f} ms "
                  f"({time.perf_counter() - started:.0f} s)", flush=True)

    # objects: each observation traced to the object behind its 2D track
    per_object: dict[Any, list[tuple[float, float, float]]] = defaultdict(list)
    label_ok = label_total = 0
    for stamp, track, x, y, label in observations:
        if not track_votes.get(track):
            continue
        key = track_votes[track].most_common(1)[0][0]
        if key not in truth_objects:
            continue  # a mover seen by the camera: scored as a mover
        per_object[key].append((stamp, x, y))
        obj = truth_objects[key]
        category = CATEGORIES.get(obj.category)
        names = {obj.label, *(category.paraphrases if category else ())}
        label_ok += label in names
        label_total += 1
    errors = []
    for key, seen in per_object.items():
        stamps = [s for s, _, _ in seen]
        if max(stamps) - min(stamps) < 1.0:
            continue
        mx, my = np.median([[x, y] for _, x, y in seen], axis=0)
        px, py, _ = truth_objects[key].position
        errors.append(math.hypot(mx - px, my - py))
    perception.close()
    all_pairs = [p for pairs in state_pairs.values() for p in pairs]
    return {
        "ticks": len(frame_ms),
        "distance_m": round(sim.path.length_m, 1),
        "frame_ms": frame_ms,
        "stages": stages,
        "ego_errors": ego_errors,
        "object_errors": errors,
        "label_ok": label_ok / label_total if label_total else None,
        "state_pairs": state_pairs,
        "mover_state_f1": macro_f1(all_pairs),
        "velocity_errors": velocity_errors,
        "contacts": sim.contacts.count,
    }


def score_movers(tracks: MoverTracks, truth: MoverTracks, state_pairs: dict, velocity_errors: list) -> None:
    agents = [a for a in truth.tracks if a.label in CLASSES]
    if not tracks.tracks or not agents:
        return
    est = np.array([[t.box.center.x, t.box.center.y] for t in tracks.tracks])
    true = np.array([[a.box.center.x, a.box.center.y] for a in agents])
    cost = np.linalg.norm(est[:, None] - true[None], axis=2)
    for r, c in zip(*linear_sum_assignment(np.where(cost <= 1.0, cost, 1e6)), strict=True):
        if cost[r, c] > 1.0:
            continue
        track, agent = tracks.tracks[r], agents[c]
        predicted, actual = coarse(track.motion_state), coarse(agent.motion_state)
        if predicted is not None and actual is not None:
            state_pairs[CLASSES[agent.label]].append((actual, predicted))
        if agent.motion_state is MotionState.DYNAMIC and track.motion_state is not MotionState.UNKNOWN:
            velocity_errors.append(math.hypot(track.velocity.x - agent.velocity.x, track.velocity.y - agent.velocity.y))


# --- run 2 ----------------------------------------------------------------------------------


def run_without_gnss(world: Any, route: np.ndarray, args: argparse.Namespace) -> dict[str, Any]:
    """GNSS cut after GNSS_CUT_S: ego + LiDAR odometry (fused at once, and a tick late against
    the pose marked at the sweep), and ego alone, side by side."""
    sim = Simulation(world, SimulationConfig(camera_every=10**9), seed=args.seed + 1, start=start_state(route))
    options = PerceptionOptions()
    with_lidar = EgoEstimator(world.frame, options.ego)
    late = EgoEstimator(world.frame, options.ego)
    without = EgoEstimator(world.frame, options.ego)
    odometry = LidarOdometry(options.odometry, sim.config.lidar.T_base_lidar)
    driven_from, waiting = None, None
    for out in follow(sim, route, speed=1.3):
        gnss = out.stamp < GNSS_CUT_S
        for ego in (with_lidar, late, without):
            feed_ego(ego, out.messages, gnss)
        if waiting is not None:  # last tick's increment, after this tick's GNSS, IMU and wheels
            late.update_relative_pose(waiting.stamp, waiting.dx, waiting.dy, waiting.dyaw, waiting.cov,
                                      stamp_from=waiting.stamp_from)
        if not gnss and driven_from is None:
            driven_from = sim.path.length_m
        late.mark_pose(out.stamp)
        waiting = odometry.register(out.stamp, np.asarray(out.messages["lidar"].points))
        if (inc := waiting) is not None:
            with_lidar.update_relative_pose(inc.stamp, inc.dx, inc.dy, inc.dyaw, inc.cov, stamp_from=inc.stamp_from)
    truth = out.truth_robot.pose
    driven = sim.path.length_m - (driven_from or 0.0)

    def drift(ego: EgoEstimator) -> float:
        p = ego.state_message(out.stamp).pose
        return round(100.0 * math.hypot(p.x - truth.x, p.y - truth.y) / max(driven, 1e-9), 3)

    return {"driven_m": round(driven, 1), "with_lidar": drift(with_lidar), "with_lidar_late": drift(late),
            "without_lidar": drift(without),
            "odometry_counts": dict(odometry.counts)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.perception", description=__doc__.split("\n\n")[0])
    parser.add_argument("--length", type=float, default=500.0, help="route length, m")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--map", type=Path, default=None)
    parser.add_argument("--quick", action="store_true", help="a 60 m route: a smoke run")
    parser.add_argument("--wait-for-odometry", action="store_true",
                        help="run 1 waits for each sweep's kiss-icp registration (odometry_late off)")
    args = parser.parse_args(argv)
    if args.quick:
        args.length = 60.0
    world, route = setup(args)

    print("run 1: all sensors", flush=True)
    one = run_all_sensors(world, route, args)
    frame = one["frame_ms"][5:] or one["frame_ms"]  # the first sweeps build kiss-icp's map
    print(f"  frame (sweep + camera): p50 {pct(frame, 50)} ms, p95 {pct(frame, 95)} ms "
          f"(target p95 <= {TARGET_FRAME_P95_MS:.0f} ms) over {one['ticks']} ticks, {one['distance_m']} m")
    for stage, values in sorted(one["stages"].items()):
        print(f"    {stage:<22} p50 {pct(values, 50)}  p95 {pct(values, 95)}")
    errors = one["object_errors"]
    within = float(np.mean([e <= 1.0 for e in errors])) if errors else None
    print(f"  objects seen >= 1 s: {len(errors)}; error p50 {pct(errors, 50)} m, p90 {pct(errors, 90)} m, "
          f"max {pct(errors, 100)} m; within 1.0 m: {within}; labels among the truth's paraphrases: {one['label_ok']}")
    for cls, pairs in one["state_pairs"].items():
        print(f"  movers, {cls}: {len(pairs)} matched sweeps; {precision_recall(pairs, 'moving')}; "
              f"{precision_recall(pairs, 'still')}; macro F1 {macro_f1(pairs)}")
    print(f"  mover state macro F1 {one['mover_state_f1']}; velocity error p50 {pct(one['velocity_errors'], 50)} m/s, "
          f"p90 {pct(one['velocity_errors'], 90)} m/s")
    print(f"  ego error with GNSS: p50 {pct(one['ego_errors'], 50)} m, p95 {pct(one['ego_errors'], 95)} m")

    print(f"run 2: GNSS cut after {GNSS_CUT_S:.0f} s", flush=True)
    two = run_without_gnss(world, route, args)
    print(f"  drift over {two['driven_m']} m: {two['with_lidar']} % with LiDAR odometry "
          f"({two['with_lidar_late']} % fused a tick late), {two['without_lidar']} % with wheels + IMU only; "
          f"kiss-icp {two['odometry_counts']}")

    result = {
        "frame_ms_p50": pct(frame, 50),
        "frame_ms_p95": pct(frame, 95),
        "frame_p95_pass": bool(frame) and pct(frame, 95) <= TARGET_FRAME_P95_MS,
        "stage_ms_p50": {stage: pct(values, 50) for stage, values in sorted(one["stages"].items())},
        "object_error_m_p50": pct(errors, 50),
        "object_error_m_p90": pct(errors, 90),
        "objects_scored": len(errors),
        "objects_within_1m": None if within is None else round(within, 3),
        "label_paraphrase_rate": None if one["label_ok"] is None else round(one["label_ok"], 3),
        "mover_state_f1": one["mover_state_f1"],
        "mover_state_f1_by_class": {cls: macro_f1(p) for cls, p in one["state_pairs"].items()},
        "mover_velocity_error_mps_p50": pct(one["velocity_errors"], 50),
        "ego_error_m_p95_gnss": pct(one["ego_errors"], 95),
        "ego_drift_pct_no_gnss": two["with_lidar"],
        "ego_drift_pct_no_gnss_late": two["with_lidar_late"],
        "ego_drift_pct_no_gnss_wheels_imu": two["without_lidar"],
        "route_m": round(route_length(route), 1),
        "driven_no_gnss_m": two["driven_m"],
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
