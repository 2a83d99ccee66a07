"""`make demo`: the whole stack with the simulator, a language goal over HTTP, the drive to it.

The hub and the six services start (the simulator on central Helsinki, or on the map given,
every service on that map and on the simulator's clock); once perception publishes its ego state the bus is shown for a few seconds and the
graph's snapshot summarised; the goal is POSTed to the retrieval API, and its progress
(state, distance left, speed, what the controller is doing) printed every few seconds until
the planner reports it reached or failed, or the time runs out. The outcome (reached or not,
path length, collisions, simulated time) is printed, and a picture of the run (the map's
buildings, the graph's objects, the trajectory, the target) written as a PNG. Then everything
stops with SIGTERM and each exit status is printed (all 0)."""

from __future__ import annotations

import asyncio
import json
import time
from collections import Counter
from pathlib import Path

from shared.bus import Bus
from shared.config import ZenohSettings
from shared.graph_replica import fetch_snapshot
from shared.http_client import get_text, post_goal
from shared.keys import SERVICES, KeySpace, alive_pattern, everything, parse_alive, sim_key
from shared.launcher import Supervisor, service_specs
from shared.messages import ControlCommand, EgoState, Health, NavState, NavStatus
from shared.monitor import RateMeter, describe

DEMO_GOAL = "take me to the Ateneum art museum"  # about 300 m along the footpaths from the start


def goal_on(map_file: Path, walk_m: float = 300.0) -> str:
    """A goal for the demo on another map: the named building whose nearest side is closest to
    `walk_m` along the footpaths from where the simulator starts the robot (the footpath node
    nearest the map's centre)."""
    import networkx as nx

    from shared.world import load_world

    world = load_world(map_file, synthetic_density=0)
    walk = world.walk_network.largest_component()
    start = walk.node_xy(walk.nearest_node(0.0, 0.0))
    best: tuple[float, str] | None = None
    for building in world.buildings:
        if not building.name:
            continue
        try:
            metres = walk.path_length_to_area(start, building.footprint)
        except nx.NetworkXNoPath:
            continue
        if best is None or abs(metres - walk_m) < abs(best[0] - walk_m) - 0.5:  # the first of a tie
            best = (metres, building.names.get("name:en", building.name))
    if best is None:
        raise ValueError(f"{map_file} has no named building the footpaths reach: give the demo a --goal")
    return f"take me to {best[1]}"


async def run_demo(hub: str, seconds: float, http_port: int = 8088, goal_text: str | None = None,
                   drive_s: float = 480.0, picture: str | None = "var/demo/run.png", map_file: Path | None = None,
                   extra_env: dict[str, str] | None = None) -> int:
    if goal_text is None:
        goal_text = DEMO_GOAL if map_file is None else await asyncio.to_thread(goal_on, map_file)
    env = {"CAUSALNAV_RETRIEVAL__HTTP_PORT": str(http_port), **(extra_env or {})}
    supervisor = Supervisor(service_specs(list(SERVICES), hub=hub, extra_env=env), grace_s=8.0)
    print(f"== starting the hub on {hub} and {len(SERVICES)} services", flush=True)
    await supervisor.start()
    ok = False
    try:
        async with Bus(ZenohSettings(mode="client", connect=[hub], listen=[])) as bus:
            deadline = time.monotonic() + 30
            alive: set[str] = set()
            while time.monotonic() < deadline and alive != set(SERVICES):
                alive = {parse_alive(k)[1] for k in await bus.alive(alive_pattern(), timeout=0.5)}
                await asyncio.sleep(0.3)
            print(f"== alive: {', '.join(sorted(alive))}", flush=True)
            missing = set(SERVICES) - alive
            if missing:
                print(f"== NOT alive after 30 s: {', '.join(sorted(missing))}", flush=True)
                return 1

            # the simulator loads its map and builds the scene (a few seconds) before its first tick
            clock = bus.subscribe(sim_key("clock"))
            try:
                await clock.next_raw(60.0)
            except TimeoutError:
                print("== the simulator did not start ticking within 60 s", flush=True)
                return 1
            clock.close()
            # perception waits for the map frame and the LiDAR mount, then starts its odometry
            ego = bus.subscribe(KeySpace().ego_state, EgoState)
            try:
                state = (await ego.recv(timeout=60.0)).message
                print(f"== perception's first ego state: {state.lat:.6f}, {state.lon:.6f} from {', '.join(state.sources)}", flush=True)
            except TimeoutError:
                print("== perception published no ego state within 60 s", flush=True)
                return 1
            ego.close()
            await asyncio.sleep(2.0)  # past the first sweeps, which build kiss-icp's map
            print(f"== the bus for {seconds:.0f} s (causalnav monitor --rate shows the same)", flush=True)
            sub = bus.subscribe(everything(), queue_size=4096)
            meter = RateMeter()
            shown: set[str] = set()
            end = time.monotonic() + seconds
            while (left := end - time.monotonic()) > 0:
                try:
                    raw = await sub.next_raw(left)
                except TimeoutError:
                    break
                record = describe(raw, bus.max_payload)
                meter.add(raw.key, raw.size, record.get("type"))
                if record.get("type") == "Health" and raw.key not in shown:
                    shown.add(raw.key)
                    h = record["message"]
                    print(f"   health {h['service']:<10} pid {h['pid']:<7} uptime {h['uptime_s']:6.1f} s  loop lag {h['loop_lag_ms']:.1f} ms", flush=True)
            for line in meter.report(seconds):
                print(f"   {line['key']:<40} {line['type'] or '?':<10} {line['hz']:7.1f} Hz {line['bytes_per_s']:9.0f} B/s", flush=True)
            graph = await fetch_snapshot(bus, KeySpace().graph_snapshot, timeout=5.0)
            if graph is not None:
                kinds = Counter(n.kind.value for n in graph.nodes)
                print(f"== the Embodied Graph at seq {graph.seq}: " + ", ".join(f"{n} {k}" for k, n in sorted(kinds.items())), flush=True)
                for node in sorted((n for n in graph.nodes if n.kind.value == "object"), key=lambda n: -n.observations)[:5]:
                    print(f"   object {node.label!r} seen {node.observations}x at {node.lat:.6f}, {node.lon:.6f}", flush=True)
            else:
                print("== the graph service did not answer its snapshot query", flush=True)
            keys = KeySpace()
            truth = bus.subscribe(sim_key("truth/robot"), EgoState, queue_size=4096)
            statuses = bus.subscribe(keys.nav_status, NavStatus, queue_size=256)
            commands = bus.subscribe(keys.control_cmd, ControlCommand, queue_size=16)
            sim_health = bus.subscribe(keys.health("sim"), Health, queue_size=16)
            goal = await _post_goal(http_port, goal_text)
            if goal is None:
                return 1
            target = goal["target"]
            print(f"== POST /v1/goals {{'instruction': {goal_text!r}}} → goal {goal['goal_id']}: {target['kind']} "
                  f"{target['label']!r} at {target['lat']:.6f}, {target['lon']:.6f} (score {target['score']:.3f}, "
                  f"{goal['backend']}); alternatives: {', '.join(repr(a['label']) for a in goal['alternatives'][:2])}", flush=True)
            outcome = await _drive(goal["goal_id"], truth, statuses, commands, sim_health, drive_s)
            _print_outcome(outcome)
            if picture:
                snapshot = await fetch_snapshot(bus, keys.graph_snapshot, timeout=5.0)
                path = await asyncio.to_thread(_draw, picture, outcome, target, snapshot, map_file)
                print(f"== the picture of the run: {path}", flush=True)
            reply = await asyncio.to_thread(get_text, f"http://127.0.0.1:{http_port}/v1/services")
            print(f"== GET /v1/services on the retrieval API: {len(json.loads(reply))} services listed", flush=True)
            ok = outcome["state"] == NavState.REACHED.value
    finally:
        print("== stopping", flush=True)
        codes = await supervisor.stop()
    print(f"== exit statuses: {codes}", flush=True)
    return 0 if ok else 1


async def _post_goal(http_port: int, instruction: str) -> dict | None:
    """POST the goal; the graph may still be filling the retrieval service's replica (409)."""
    reply = await post_goal(http_port, {"instruction": instruction}, wait_s=30.0)
    if reply.goal is None:
        print(f"== POST /v1/goals failed: {reply.why}", flush=True)
    return reply.goal


async def _drive(goal_id: str, truth, statuses, commands, sim_health, drive_s: float) -> dict:
    """Follow the goal until the planner ends it or `drive_s` simulated seconds pass."""
    track: list[tuple[float, float, float]] = []  # stamp, x, y of the true robot
    state, remaining, reason = "planning", None, ""
    contacts0 = contacts = None
    touched: list[tuple[float, float]] = []
    started = None
    last_print = -1e9
    while True:
        try:
            received = await truth.recv(timeout=10.0)
        except TimeoutError:
            reason = "the simulator stopped ticking"
            break
        pose = received.message.pose
        stamp = received.message.stamp
        started = stamp if started is None else started
        track.append((stamp, pose.x, pose.y))
        while (s := statuses.latest()) is not None:
            if s.message.goal_id == goal_id:
                state, remaining, reason = s.message.state.value, s.message.distance_remaining_m, s.message.reason
        if (h := sim_health.latest()) is not None:
            before = contacts
            contacts = int(h.message.extra.get("contacts", 0))
            contacts0 = contacts if contacts0 is None else contacts0
            if before is not None and contacts > before:  # where it was (the report comes once a second)
                touched.append((pose.x, pose.y))
        if stamp - last_print >= 10.0:
            last_print = stamp
            c = commands.latest()
            doing = f"v {c.message.linear:.2f} m/s, {c.message.reason}" if c is not None else "no command yet"
            left = f"{remaining:.0f} m left" if remaining is not None else "distance not known yet"
            print(f"   t+{stamp - started:5.0f} s  {state:<10} {left:<16} at ({pose.x:7.1f}, {pose.y:7.1f})  {doing}", flush=True)
        if state in (NavState.REACHED.value, NavState.FAILED.value, NavState.CANCELLED.value):
            break
        if stamp - started > drive_s:
            reason = f"not there after {drive_s:.0f} s"
            break
    xy = [(x, y) for _, x, y in track]
    length = sum(((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5 for (x0, y0), (x1, y1) in zip(xy[:-1], xy[1:], strict=True))
    return {"state": state, "reason": reason, "path_m": length, "time_s": (track[-1][0] - track[0][0]) if track else 0.0,
            "collisions": (contacts - contacts0) if contacts is not None and contacts0 is not None else None,
            "remaining_m": remaining, "track": xy, "contacts_at": touched}


def _print_outcome(outcome: dict) -> None:
    if outcome["state"] == NavState.REACHED.value:
        verdict = "REACHED" + (f" ({outcome['reason']})" if outcome["reason"] else "")
    else:
        verdict = f"NOT reached ({outcome['state']}: {outcome['reason']})"
    collisions = "unknown" if outcome["collisions"] is None else outcome["collisions"]
    print(f"== outcome: {verdict}; path {outcome['path_m']:.1f} m in {outcome['time_s']:.1f} s of simulated time; "
          f"collisions {collisions}", flush=True)


def _draw(path: str, outcome: dict, target: dict, snapshot, map_file: Path | None = None) -> str:
    """The map's buildings around the run, the graph's objects, the trajectory and the target."""
    from shared.run_picture import RunPicture, draw_run
    from shared.world import load_world

    world = load_world(map_file, synthetic_density=0)
    goal_xy = world.frame.xy_from_lonlat([target["lon"], target["lat"]])[0]
    objects = [(n.position.x, n.position.y) for n in snapshot.nodes if n.kind.value == "object"] if snapshot is not None else []
    verdict = "reached" if outcome["state"] == NavState.REACHED.value else outcome["state"]
    picture = RunPicture(title=f"CausalNav demo: {verdict}, {outcome['time_s']:.0f} s, collisions {outcome['collisions']}",
                         trail=outcome["track"], target=(float(goal_xy[0]), float(goal_xy[1])),
                         target_label=f"target: {target['label']}", objects=objects,
                         contacts=outcome.get("contacts_at", []))
    return str(draw_run(path, picture, world))
