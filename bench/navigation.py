"""The paper's tables, through the whole stack: every service its own process on a real bus, the
simulator in lockstep, goals in words over HTTP.

    causalnav bench [--map FILE] [--tasks FILE] [--trials N] [--seed S] [--variants a,b,...]
                    [--quick] [--out DIR]          (or python -m bench.navigation ...)

1. **Tasks**: the file given (the simulator's task format, targets by lat/lon), or made for the
   map (`services.sim.make_tasks`: 25 a range, 2 with `--quick`); copied to `OUT/tasks.json`.
2. **Exploration** (once, then cached): the stack with the simulator's autopilot driving a
   coverage route over the walking network of an area (`--explore-area`; by default the area
   the tasks are made in, or a given task file's bounding box and 30 m) while perception sees
   and the graph service maps; the buildings come from the map, the objects only from
   perception. The route depends on the map and the area alone: the simulator is not given
   the task file, so that nobody tells the robot where its goals will be
   (`services.sim.exploration`). `--explore past-targets` drives past every task's target
   instead, as older runs did; its numbers are labelled so. The graph's SQLite store is kept
   in `var/bench/cache/graph-<key>.sqlite`, keyed by the map, the area and the route's
   parameters (or the tasks, for past-targets), the seed and the graph's settings, and
   reused by later runs.
3. **Episodes**: per variant and trial a fresh stack on a copy of that graph, the simulator in
   lockstep (each tick waits for control's command and perception's tracks) running the
   tasks; at the start of each the harness POSTs its instruction to the retrieval API, and
   only once the API has answered (a goal, or a refusal with its reason) does the episode's
   clock start (`sim.episode_start=goal`); the simulator scores it when the robot has stopped
   at the target or its time is up. The harness checks itself: a goal the API does not answer
   within a minute, a service that cannot run as configured (a map that is not the robot's)
   or an episode scored before its goal was posted stops the run with the reason
   (`HarnessError`), never a miss in a table; a route over 20x the straight line to its goal
   is logged as suspect with both numbers.
4. **The α / β / γ ablation** (`bench.goal_ablation`, seconds, no episodes): over the explored
   graph, the goal each setting would send the robot to for each task, its accuracy and the
   walking distance to it (planned TL).
5. **Tables** under `OUT`: Markdown, CSV and a PNG each, and `summary.json`, which is also the
   last line printed. Tables I and III give SR and SPL at the paper's 10 m and at 3 m, and each
   episode's diagnosis (`bench.diagnosis`): how far its goal resolved from the truth, whether
   its target was in the explored graph, and the class of each miss (`failures.md` lists them).

Variants: `causalnav` (everything as shipped), `no-cbf` (the controller without barrier
functions), `velocity-filter` (the graph keeps movers out by a velocity threshold instead of
corridors; explored with it too), `flat` (goals found by scoring every node at once instead of
descending the hierarchy): Table I. `changed` and `changed-frozen` (the world a day later,
with and without online graph updates): Table III. Table IV is the per-cycle latency of the
CausalNav runs, and the real-time factor is simulated over wall seconds in the episodes.
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import hashlib
import json
import math
import os
import shutil
import socket
import sqlite3
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench import diagnosis, goal_ablation
from bench.progress import PhaseBars
from services.planner.global_route import suspect_route
from services.sim.exploration import ExploreArea, area_polygon, coverage_route
from services.sim.scoring import RANGES, SUCCESS_RADIUS_M
from services.sim.tasks import Task, dump_tasks, load_tasks
from shared.bus import Bus
from shared.config import ZenohSettings
from shared.geodesy import haversine_m
from shared.http_client import delete, get_text, post_goal
from shared.keys import SERVICES, KeySpace
from shared.launcher import Supervisor, service_specs
from shared.messages import (
    ControlStatus,
    EgoState,
    EpisodeGoal,
    EpisodeResult,
    GlobalPlan,
    Health,
    NavStatus,
    Phase,
    SimPhase,
)
from shared.world.identity import file_sha256

CACHE = Path("var/bench/cache")  # explored graphs, reused across runs (--cache)
# part of the cache key: raised when the exploration itself changes (its route, its driving, the
# world it sees), so that a graph explored the old way is not reused
EXPLORATION_VERSION = 4  # 3: map objects stand on their base (they were half underground); 4: coverage routes
TASKS_MARGIN_M = 30.0  # the default area round a task file: its bounding box grown by this


@dataclass(frozen=True)
class Exploration:
    """How the robot explores before its tasks: a coverage route over an area (blind to the
    tasks) or, labelled as such, past every task's target."""

    route: str = "coverage"  # or "past-targets"
    area: ExploreArea | None = None
    km: float | None = None
    cover_m: float = 12.0

    @property
    def label(self) -> str:
        if self.route == "past-targets":
            return "past every target (the route knows the tasks)"
        cap = f", at most {self.km:g} km" if self.km else ""
        return f"coverage of {self.area.describe()} (edges within {self.cover_m:g} m{cap}; blind to the tasks)"

    def env(self, tasks_file: Path) -> dict[str, str]:
        """The simulator's settings for it; a coverage exploration is not given the task file."""
        if self.route == "past-targets":
            return {"CAUSALNAV_SIM__TASKS": str(tasks_file.resolve()), "CAUSALNAV_SIM__EXPLORE_ROUTE": "past_targets"}
        env = {"CAUSALNAV_SIM__EXPLORE_ROUTE": "coverage", "CAUSALNAV_SIM__EXPLORE_COVER_M": str(self.cover_m),
               "CAUSALNAV_SIM__EXPLORE_AREA": self.area.model_dump_json(exclude_none=True)}
        if self.km is not None:
            env["CAUSALNAV_SIM__EXPLORE_KM"] = str(self.km)
        return env

    def identity(self, tasks_file: Path) -> bytes:
        """What the explored graph depends on besides the map, seed and graph settings: the
        area and the route's parameters, or for past-targets the tasks themselves."""
        if self.route == "past-targets":
            return b"past-targets\0" + tasks_file.read_bytes()
        return json.dumps({"area": self.area.model_dump(mode="json"), "km": self.km, "cover_m": self.cover_m},
                          sort_keys=True).encode()


def parse_area(spec: str | None, tasks: list[Task], area_m: float | None, tasks_given: bool) -> ExploreArea:
    """`--explore-area`: `R` (metres round the map's origin), `R@LAT,LON`, a GeoJSON file with a
    polygon, `tasks` or `tasks+M` (the task file's bounding box grown by M metres, default 30),
    `all` (the whole map). Default: the area tasks are made in (`--area-m` round the origin and
    20 m more), or round a given task file its bounding box grown by 30 m."""
    if spec is None:
        if tasks_given:
            spec = f"tasks+{TASKS_MARGIN_M:g}"
        else:
            return ExploreArea(radius_m=area_m + 20.0) if area_m else ExploreArea()
    spec = spec.strip()
    if spec == "all":
        return ExploreArea()
    if spec == "tasks" or spec.startswith("tasks+"):
        margin = float(spec[6:]) if spec.startswith("tasks+") else TASKS_MARGIN_M
        if not math.isfinite(margin) or margin < 0:
            raise ValueError(f"--explore-area {spec}: the margin must be a number of metres >= 0")
        lats = [p for t in tasks for p in (t.target.lat, t.start.lat)]
        lons = [p for t in tasks for p in (t.target.lon, t.start.lon)]
        mid = math.radians((min(lats) + max(lats)) / 2)
        dlat, dlon = margin / 111_320.0, margin / (111_320.0 * max(math.cos(mid), 1e-6))
        s_, n_, w_, e_ = min(lats) - dlat, max(lats) + dlat, min(lons) - dlon, max(lons) + dlon
        return ExploreArea(polygon=[(s_, w_), (s_, e_), (n_, e_), (n_, w_)])
    if "@" in spec or spec.replace(".", "", 1).isdigit():
        radius, _, at = spec.partition("@")
        centre = tuple(float(v) for v in at.split(",")) if at else None
        if centre is not None and len(centre) != 2:
            raise ValueError(f"--explore-area {spec}: a centre is LAT,LON")
        return ExploreArea(radius_m=float(radius), centre=centre)
    path = Path(spec)
    if not path.exists():
        raise ValueError(f"--explore-area {spec}: not a radius, 'tasks', 'all' or a GeoJSON file")
    return ExploreArea(polygon=geojson_ring(json.loads(path.read_text()), spec))


def geojson_ring(data: Any, source: str) -> list[tuple[float, float]]:
    """The outer ring of the first polygon in a GeoJSON object, as (lat, lon) pairs."""
    if data.get("type") == "FeatureCollection":
        for feature in data.get("features", []):
            try:
                return geojson_ring(feature, source)
            except ValueError:
                continue
        raise ValueError(f"{source}: no polygon in the feature collection")
    geometry = data.get("geometry", data) if data.get("type") == "Feature" else data
    kind, coords = geometry.get("type"), geometry.get("coordinates")
    if kind == "MultiPolygon" and coords:
        coords, kind = coords[0], "Polygon"
    if kind != "Polygon" or not coords:
        raise ValueError(f"{source}: not a polygon")
    return [(float(lat), float(lon)) for lon, lat, *_ in coords[0]]


def planned_coverage(map_file: Path | None, plan: Exploration) -> dict[str, Any]:
    """The coverage route's figures (its length, the area's edges, the fraction within reach),
    computed here as the simulator computes it: the same pure function on the same map."""
    from shared.world import load_world

    world = load_world(map_file, synthetic_density=0)
    area = area_polygon(plan.area, lambda lat, lon: world.frame.to_enu(lat, lon, 0.0), bounds=world.bounds)
    route = coverage_route(world.walk_network.largest_component(), area, cover_m=plan.cover_m,
                           max_m=plan.km * 1000.0 if plan.km else None)
    return route.summary()


@dataclass(frozen=True)
class Variant:
    name: str
    title: str
    table: str  # "table1" or "table3"
    env: dict[str, str] = field(default_factory=dict)  # for every service of its runs
    graph_env: dict[str, str] = field(default_factory=dict)  # also for its exploration: a graph of its own
    mode: str = "hierarchical"  # how goals are resolved


# the changed world of Table III: what appeared by day 1, per 100 m of path (enough new things
# in the task area for a table; the simulator's default day of change adds a sixth as many)
NEW_PER_100M = 0.3

VARIANTS = {v.name: v for v in (
    Variant("causalnav", "CausalNav", "table1"),
    Variant("no-cbf", "without barrier functions", "table1", env={"CAUSALNAV_CONTROL__CONTROLLER__BARRIERS": "false"}),
    Variant("velocity-filter", "velocity threshold, no corridors", "table1",
            graph_env={"CAUSALNAV_GRAPH__CORE__DYNAMIC_FILTER": "velocity"}),
    Variant("flat", "flat retrieval", "table1", mode="flat"),
    # the map's small objects as prior nodes: an option, never the default, reported apart
    Variant("map-priors", "with the map's objects as priors", "table1",
            graph_env={"CAUSALNAV_GRAPH__CORE__MAP_LAYER__OBJECT_PRIORS": "true"}),
    Variant("changed", "a day later, online updates", "table3",
            env={"CAUSALNAV_SIM__DAY": "1", "CAUSALNAV_SIM__NEW_OBJECTS_PER_100M": str(NEW_PER_100M)}),
    Variant("changed-frozen", "a day later, no online updates", "table3",
            env={"CAUSALNAV_SIM__DAY": "1", "CAUSALNAV_SIM__NEW_OBJECTS_PER_100M": str(NEW_PER_100M),
                 "CAUSALNAV_GRAPH__ONLINE_UPDATES": "false"}),
)}
DEFAULT_VARIANTS = ("causalnav", "no-cbf", "velocity-filter", "flat", "changed", "changed-frozen")
QUICK_VARIANTS = ("causalnav",)


def log(line: str) -> None:
    print(line, flush=True)


class HarnessError(RuntimeError):
    """The benchmark's own machinery failed, not the system it measures: a goal the API did not
    answer, a service that cannot run as configured, an episode scored before its goal was
    posted. The run stops with the reason; nothing of it is scored as a miss."""


GOAL_POST_S = 60.0  # how long a goal may take to be posted and answered (a first goal embeds the graph's names)
API_READY_S = 120.0  # how long the API may take to hold the graph before the first goal


# --- one stack -------------------------------------------------------------------------------

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Session:
    """What one run of the stack saw: the phases, the scores, the latencies."""

    results: list[EpisodeResult] = field(default_factory=list)
    goals: list[dict[str, Any]] = field(default_factory=list)  # per episode: what the instruction resolved to
    solve_ms: list[float] = field(default_factory=list)
    health: dict[str, list[dict[str, Any]]] = field(default_factory=dict)  # service → its extras over time
    cpu_s: dict[str, float] = field(default_factory=dict)  # service → CPU seconds over the phase run
    sim_s: float = 0.0  # simulated seconds in the phase that was run
    wall_s: float = 0.0
    explored_m: float = 0.0
    finished: bool = False
    why: str = ""


async def run_stack(env: dict[str, str], log_file: Path, wall_limit_s: float, mode: str = "hierarchical",
                    progress: Any = None, on_phase: Callable[[SimPhase], None] | None = None) -> Session:
    """Start the hub and the six services with `env`; follow the simulator's phases, POSTing each
    episode's instruction and telling the simulator when it was answered (its clock starts then);
    stop when it says done (or at `wall_limit_s`). The services' output goes to `log_file`.
    `HarnessError` when the harness cannot do its part (see the module's docstring)."""
    hub = f"tcp/127.0.0.1:{free_port()}"
    http_port = free_port()
    env = {**env, "CAUSALNAV_RETRIEVAL__HTTP_PORT": str(http_port)}
    log_file.parent.mkdir(parents=True, exist_ok=True)
    sink = log_file.open("w", buffering=1)  # line by line: the log is followed while it runs
    supervisor = Supervisor(service_specs(list(SERVICES), hub=hub, extra_env=env), grace_s=10.0,
                            out=lambda line: sink.write(line + "\n"), colour=False)
    session = Session()
    await supervisor.start()
    started = time.monotonic()
    try:
        async with Bus(ZenohSettings(mode="client", connect=[hub], listen=[])) as bus:
            keys = KeySpace()
            phases = bus.subscribe(keys.sim_truth("phase"), SimPhase, queue_size=256)
            episodes = bus.subscribe(keys.sim_truth("episode"), EpisodeResult, queue_size=256)
            control = bus.subscribe(keys.control_state, ControlStatus, queue_size=4096)
            health = bus.subscribe(keys.all_health, Health, queue_size=1024)
            statuses = bus.subscribe(keys.nav_status, NavStatus, queue_size=1024)
            egos = bus.subscribe(keys.ego_state, EgoState, queue_size=64)
            plans = bus.subscribe(keys.global_plan, GlobalPlan, queue_size=64)
            announcer = bus.publisher(keys.sim_episode_goal, EpisodeGoal)
            announced: EpisodeGoal | None = None  # the newest episode's goal, said until the simulator took it
            api_ready = False
            last_status: dict[str, NavStatus] = {}
            cpu_marks: dict[tuple[str, int], tuple[float, float]] = {}  # (service, pid) → its first and latest cpu_s
            posted: set[int] = set()
            phase: SimPhase | None = None
            first: SimPhase | None = None
            wall_first = started
            while True:
                if supervisor.fatal is not None:
                    raise HarnessError(supervisor.fatal)
                if time.monotonic() - started > wall_limit_s:
                    session.why = f"stopped after {wall_limit_s:.0f} s of wall time"
                    break
                try:
                    got = await phases.recv(timeout=1.0)
                    phase = got.message
                except TimeoutError:
                    pass
                for c in control.take_all():
                    if c.message.solve_ms is not None:
                        session.solve_ms.append(c.message.solve_ms)
                for h in health.take_all():
                    session.health.setdefault(h.message.service, []).append(dict(h.message.extra))
                    if first is not None:  # from the first phase on: not the services' start-up
                        count_cpu(cpu_marks, h.message, session.cpu_s)
                for st in statuses.take_all():
                    last_status[st.message.goal_id] = st.message
                for p in plans.take_all():
                    note_route(session.goals, p.message)
                for e in episodes.take_all():
                    goal = next((g for g in session.goals if g["index"] == e.message.index), None)
                    if goal is None:
                        raise HarnessError(f"episode {e.message.task_id} was scored before its goal was posted "
                                           "(is the simulator's episode_start 'goal'?)")
                    session.results.append(e.message)
                    if (st := last_status.get(goal.get("goal_id") or "")) is not None:
                        goal["planner"] = {"state": st.state.value, "reason": st.reason,
                                           "remaining_m": st.distance_remaining_m}
                    if goal.get("goal_id"):
                        # the episode is over: its goal too (a goal still looking round, or driving
                        # when the time ran out, would move the robot in the next episode, the more
                        # so if that one's goal is refused and nothing replaces it)
                        await asyncio.to_thread(delete, f"http://127.0.0.1:{http_port}/v1/goals/{goal['goal_id']}")
                    if progress is not None:
                        progress(e.message, goal, session)
                if phase is None:
                    continue
                if first is None:
                    first, wall_first = phase, time.monotonic()
                if on_phase is not None:
                    on_phase(phase)
                session.explored_m = max(session.explored_m, phase.explored_m)
                session.sim_s = phase.stamp - first.started
                session.wall_s = time.monotonic() - wall_first
                if phase.phase == Phase.EPISODE and phase.index not in posted:
                    posted.add(phase.index)
                    if not api_ready:
                        await api_holds_the_graph(http_port, API_READY_S)
                        api_ready = True
                    # the robot was just placed: the goal is resolved from where it now is (a
                    # nearness prior), so wait until perception's estimate is of the new place
                    if not await _ego_since(egos, phase.started, 30.0):
                        log(f"   {phase.task_id}: no ego estimate of the new start within 30 s; the goal goes out all the same")
                    reply = await post_goal(http_port, {"instruction": phase.instruction, "mode": mode},
                                            wait_s=GOAL_POST_S, retry=(503,))
                    if not reply.answered:  # the API's silence or its server error: the harness's problem, not a miss
                        raise HarnessError(f"the goal of episode {phase.task_id} ({phase.instruction!r}) was not answered "
                                           f"within {GOAL_POST_S:.0f} s: {reply.why}")
                    goal = reply.goal
                    target = goal["target"] if goal else None
                    session.goals.append({"index": phase.index, "task_id": phase.task_id, "instruction": phase.instruction,
                                          "goal_id": goal["goal_id"] if goal else None,
                                          "resolved": target["label"] if target else None,
                                          "target": [target["lat"], target["lon"]] if target else None,
                                          "target_xy": [target["x"], target["y"]] if target else None,
                                          "refused": reply.why or None, **what_resolved(goal)})
                    announced = EpisodeGoal(stamp=phase.stamp, index=phase.index, task_id=phase.task_id,
                                            goal_id=goal["goal_id"] if goal else "", refused=reply.why[:2000])
                    announcer.put(announced)
                elif (phase.phase == Phase.EPISODE and phase.waiting_for_goal and announced is not None
                      and announced.index == phase.index):
                    announcer.put(announced)  # said again until the simulator has taken it
                if phase.phase == Phase.DONE:
                    # the last scores and the graph's last commit (it commits every cycle)
                    await asyncio.sleep(3.0)
                    session.results += [e.message for e in episodes.take_all()]
                    session.finished = True
                    break
    finally:
        codes = await supervisor.stop()
        sink.write(f"exit statuses: {codes}\n")
        sink.close()
    return session


def what_resolved(goal: dict[str, Any] | None) -> dict[str, Any]:
    """Of the API's answer, what the diagnosis of a miss needs: the node (id, kind, its score
    and relevance: the answer's confidence), how it was found (the summary, the anchors of a
    spatial phrase, the best three at each level of the descent) and whether it was degraded."""
    if not goal:
        return {}
    target = goal.get("target") or {}
    return {"node_id": target.get("node_id"), "kind": target.get("kind"), "score": target.get("score"),
            "relevance": target.get("relevance"), "summary": goal.get("summary", ""),
            "anchors": (goal.get("spatial") or {}).get("anchors"),
            "levels": [{"depth": level.get("depth"), "candidates": level.get("candidates"),
                        "top": [{k: t.get(k) for k in ("id", "label", "relevance")} for t in (level.get("top") or [])[:3]]}
                       for level in goal.get("explanation") or []],
            "degraded": bool(goal.get("degraded")), "reasons": list(goal.get("reasons") or [])}


async def api_holds_the_graph(http_port: int, timeout: float) -> None:
    """Until the retrieval API says it is ready (`/readyz`: its replica holds the graph), so that
    the first goal is answered by the graph and not refused for want of one; `HarnessError`
    after `timeout` wall seconds."""
    deadline = time.monotonic() + timeout
    why = "no answer"
    while time.monotonic() < deadline:
        try:
            await asyncio.to_thread(get_text, f"http://127.0.0.1:{http_port}/readyz", 5.0)
            return
        except Exception as exc:  # 503 while it syncs, or not listening yet
            why = str(exc)
        await asyncio.sleep(1.0)
    raise HarnessError(f"the retrieval API did not hold the graph within {timeout:.0f} s ({why})")


def note_route(goals: list[dict[str, Any]], plan: GlobalPlan) -> None:
    """The first route the planner made for a goal, on its record: its length and the straight
    line from where it starts to the goal's target; a route over 20x that is logged as suspect
    (a planner on another map routes kilometres for a goal metres away)."""
    goal = next((g for g in reversed(goals) if g.get("goal_id") == plan.goal_id), None)
    if goal is None or "route_m" in goal or goal.get("target_xy") is None or not len(plan.waypoints):
        return
    start, (tx, ty) = plan.waypoints[0], goal["target_xy"]
    straight = math.hypot(tx - start[0], ty - start[1])
    goal.update(route_m=round(plan.length_m, 1), straight_m=round(straight, 1))
    if suspect_route(plan.length_m, straight):
        goal["suspect_route"] = True
        log(f"   {goal['task_id']}: suspect route: {plan.length_m:.0f} m over the {plan.source} for a goal "
            f"{straight:.0f} m away in a straight line")


def count_cpu(marks: dict[tuple[str, int], tuple[float, float]], health: Health, totals: dict[str, float]) -> None:
    """Add a health report's CPU time to its service's total: per process (a restarted service is
    a new pid), from the first report seen to the latest."""
    key = (health.service, health.pid)
    first = marks[key][0] if key in marks else health.cpu_s
    marks[key] = (first, health.cpu_s)
    totals[health.service] = round(sum(b - a for (service, _), (a, b) in marks.items() if service == health.service), 3)


async def _ego_since(egos: Any, stamp: float, timeout: float) -> bool:
    """Wait for an ego estimate stamped after `stamp` (and a moment for the retrieval service
    to have it too); False on timeout."""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        try:
            got = await egos.recv(timeout=left)
        except TimeoutError:
            return False
        if got.message.stamp > stamp + 1e-6:
            await asyncio.sleep(0.2)
            return True
    return False


# --- the phases ------------------------------------------------------------------------------

def make_tasks(map_file: Path | None, per_range: int, seed: int, out: Path, area_m: float | None,
               new_on_day: int = 0) -> list[Task]:
    from services.sim import make_tasks as maker

    argv = ["--out", str(out), "--per-range", str(per_range), "--seed", str(seed)]
    if area_m is not None:
        argv += ["--area-m", str(area_m)]
    if new_on_day:
        argv += ["--day", str(new_on_day), "--new-only", "--new-per-100m", str(NEW_PER_100M)]
    if map_file is not None:
        argv += ["--map", str(map_file)]
    maker.main(argv)
    return load_tasks(out)


def cache_key(map_file: Path | None, tasks_file: Path, seed: int, graph_env: dict[str, str],
              plan: Exploration = Exploration(route="past-targets")) -> str:
    """(map, area, seed, route parameters, graph settings): two task files on one area share
    one coverage exploration; a past-targets exploration is keyed by its tasks."""
    h = hashlib.sha256()
    if map_file is not None:  # the map by its bytes: the same file anywhere is the same map
        h.update(file_sha256(map_file).encode())
    h.update(plan.identity(tasks_file))
    h.update(json.dumps([EXPLORATION_VERSION, seed, sorted(graph_env.items())]).encode())
    return h.hexdigest()[:16]


def copy_store(source: Path, target: Path) -> None:
    """A consistent copy of a SQLite store (the backup API: whatever its journal holds)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_suffix(".partial")
    partial.unlink(missing_ok=True)
    with sqlite3.connect(source) as src, sqlite3.connect(partial) as dst:
        src.backup(dst)
    os.replace(partial, target)


def base_env(map_file: Path | None, seed: int, trial: int = 0) -> dict[str, str]:
    # a trial is another crowd and other sensor noise in the same world
    # an episode's clock starts once its goal is posted and answered (`run_stack` says when)
    env = {"CAUSALNAV_SIM__SEED": str(seed + trial), "CAUSALNAV_SIM__WORLD_SEED": str(seed),
           "CAUSALNAV_SIM__LOCKSTEP": "true", "CAUSALNAV_SIM__EPISODE_START": "goal"}
    if map_file is not None:
        env["CAUSALNAV_MAP"] = str(map_file.resolve())  # one setting: every service loads this map
    return env


async def explore(map_file: Path | None, tasks_file: Path, seed: int, graph_env: dict[str, str], out: Path,
                  wall_limit_s: float, cache: Path = CACHE, bars: PhaseBars | None = None,
                  plan: Exploration = Exploration(route="past-targets")) -> tuple[Path, dict[str, Any]]:
    """The cached explored graph, exploring first if there is none."""
    key = cache_key(map_file, tasks_file, seed, graph_env, plan)
    cached = cache / f"graph-{key}.sqlite"
    info = cache / f"graph-{key}.json"
    if cached.exists() and info.exists():
        log(f"== exploration: cached graph {cached}")
        return cached, json.loads(info.read_text())
    work = out / "runs" / f"explore-{key}"
    shutil.rmtree(work, ignore_errors=True)
    store = work / "graph.sqlite"
    env = {**base_env(map_file, seed), **graph_env, **plan.env(tasks_file),
           "CAUSALNAV_SIM__EXPLORE": "only", "CAUSALNAV_GRAPH__STORE": str(store.resolve())}
    route = planned_coverage(map_file, plan) if plan.route == "coverage" else {}
    log(f"== exploration: the autopilot drives {plan.label}; perception and the graph map it "
        f"(services' output in {work / 'services.log'})"
        + (f"\n   route {route['route_m']:.0f} m over {route['edges_m']:.0f} m of walkable edges (x{route['route_over_edges']}), "
           f"{100 * route['edges_seen']:.1f} % of them within {plan.cover_m:g} m" if route else ""))
    def on_phase(phase: SimPhase) -> None:
        if bars is not None and phase.phase == Phase.EXPLORING:
            bars.update(completed=phase.explored_m, total=phase.route_m or None, note="m driven")

    if bars is not None:
        bars.start("exploration", None)
    session = await run_stack(env, work / "services.log", wall_limit_s, on_phase=on_phase)
    if not session.finished or not store.exists():
        raise RuntimeError(f"the exploration did not finish: {session.why or 'no graph store written'} "
                           f"(see {work / 'services.log'})")
    copy_store(store, cached)
    with sqlite3.connect(cached) as db:
        counts = dict(db.execute("SELECT kind, COUNT(*) FROM nodes GROUP BY kind").fetchall()) if _has_table(db, "nodes") else {}
    summary = {"route": plan.route, "label": plan.label, **({"coverage": route} if route else {}),
               "explored_m": round(session.explored_m, 1), "sim_s": round(session.sim_s, 1),
               "wall_s": round(session.wall_s, 1), "nodes": counts}
    info.write_text(json.dumps(summary))
    log(f"== explored {summary['explored_m']:.0f} m in {summary['sim_s']:.0f} s simulated, {summary['wall_s']:.0f} s wall; "
        f"graph: {counts}")
    return cached, summary


def _has_table(db: sqlite3.Connection, name: str) -> bool:
    return db.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND name=?", (name,)).fetchone() is not None


async def episodes(variant: Variant, trial: int, graph: Path, map_file: Path | None, tasks_file: Path,
                   tasks: list[Task], seed: int, out: Path, wall_limit_s: float, before: Session | None = None,
                   bars: PhaseBars | None = None, pace: float | None = None) -> Session:
    """Run the episodes of one variant and trial: all of them, or with `before` (an earlier run
    of them cut short, `--resume`) the ones it did not score, on the graph store as that run
    left it; each episode keeps its index and so its seeds. After every scored episode the run
    so far is written to its `episodes.json`, so that a run cut short loses nothing it scored.
    `pace` caps the simulated seconds per wall second (None: as fast as the stack goes)."""
    work = out / "runs" / f"{variant.name}-{trial}"
    store = work / "graph.sqlite"
    if before is not None and not before.results:
        before = None  # nothing scored: start afresh
    first = len(before.results) if before is not None else 0
    if before is None:
        shutil.rmtree(work, ignore_errors=True)
    if before is None or not store.exists():
        copy_store(graph, store)
    log_file = work / ("services.log" if first == 0 else f"services-from-{first}.log")
    env = {**base_env(map_file, seed, trial), **variant.graph_env, **variant.env, "CAUSALNAV_SIM__FIRST_TASK": str(first),
           "CAUSALNAV_SIM__TASKS": str(tasks_file.resolve()), "CAUSALNAV_GRAPH__STORE": str(store.resolve())}
    if pace is not None:
        env["CAUSALNAV_SIM__LOCKSTEP_MAX_RTF"] = str(pace)
    done = [first]
    by_id = {t.id: t for t in tasks}

    def progress(result: EpisodeResult, goal: dict[str, Any] | None, now: Session) -> None:
        done[0] += 1
        verdict = "reached" if result.success else ("timed out" if result.timed_out else "missed")
        task = by_id.get(result.task_id)
        if goal["target"] is None:
            resolved = f"no goal (refused: {goal['refused']})"
        else:
            off = haversine_m(goal["target"][0], goal["target"][1], task.target.lat, task.target.lon) if task else math.nan
            goal["resolved_off_m"] = round(float(off), 1)
            resolved = f"goal {goal['resolved']!r} {off:.0f} m from the target"
            if "route_m" in goal:
                resolved += (f"; route {goal['route_m']:.0f} m for {goal['straight_m']:.0f} m straight"
                             + (" (suspect)" if goal.get("suspect_route") else ""))
            if "planner" in goal:
                p = goal["planner"]
                resolved += f"; planner {p['state']}" + (f" ({p['reason']})" if p["reason"] else "")
        log(f"   [{variant.name} trial {trial + 1}] {done[0]}/{len(tasks)} {result.task_id} ({result.range}): {verdict}, "
            f"SPL {result.spl:.2f}, {result.path_length_m:.0f} m for {result.shortest_path_m:.0f} m"
            + (f" (free way {result.free_path_m:.0f} m, SPL {result.spl_free:.2f}), "
               if result.free_path_m is not None and result.spl_free is not None else ", ") +
            f"{result.collisions} collisions{with_what(result)}, {result.time_s:.0f} s, {result.final_distance_m:.1f} m off; "
            f"{resolved}")
        so_far = joined(before, now)
        write_run(so_far, work / "episodes.json")
        if bars is not None:
            bars.update(completed=done[0], note=f"reached {sum(r.success for r in so_far.results)} of {done[0]}")

    if first:
        log(f"== {variant.name}, trial {trial + 1}: {first} of {len(tasks)} episodes scored in {work} (--resume); "
            f"the other {len(tasks) - first} (services' output in {log_file})")
    else:
        log(f"== {variant.name}, trial {trial + 1}: {len(tasks)} episodes (services' output in {log_file})")
    if bars is not None:
        bars.start(f"{variant.name}, trial {trial + 1}", len(tasks))
        bars.update(completed=first, note=f"reached {sum(r.success for r in before.results)} of {first}" if before else "")
    session = joined(before, await run_stack(env, log_file, wall_limit_s, mode=variant.mode, progress=progress))
    if not session.finished:
        log(f"   [{variant.name} trial {trial + 1}] unfinished: {session.why}; {len(session.results)} of {len(tasks)} scored")
    write_run(session, work / "episodes.json")
    for picture in draw_episodes(session, store, map_file, work / "episodes"):
        log(f"   [{variant.name} trial {trial + 1}] wrote {picture}")
    return session


def with_what(result: EpisodeResult) -> str:
    """The contacts, " (with pedestrian, building)", when the episode had contacts and says with what."""
    return f" (with {', '.join(result.contacts_with)})" if result.contacts_with else ""


def joined(before: Session | None, after: Session) -> Session:
    """A run cut short and its resumption as one session: scores, goals and latencies of both,
    their simulated and wall time added; finished as the resumption is."""
    if before is None:
        return after
    scored = {r.index for r in before.results}  # not the goal of the episode it was cut short in
    health = {service: before.health.get(service, []) + after.health.get(service, [])
              for service in {*before.health, *after.health}}
    cpu_s = {service: before.cpu_s.get(service, 0.0) + after.cpu_s.get(service, 0.0)
             for service in {*before.cpu_s, *after.cpu_s}}
    return Session(results=before.results + after.results,
                   goals=[g for g in before.goals if g["index"] in scored] + after.goals,
                   solve_ms=before.solve_ms + after.solve_ms, health=health, cpu_s=cpu_s, sim_s=before.sim_s + after.sim_s,
                   wall_s=before.wall_s + after.wall_s, explored_m=after.explored_m, finished=after.finished,
                   why=after.why)


# the health extras that hold a cycle's latency: (service, extra, the name in the tables)
# (the loop's two branches are the simulator's too: it waits for whichever comes back last)
LATENCY_EXTRAS = (("sim", "loop_ms", "loop_sensor_to_command"), ("sim", "loop_tracks_ms", "loop_sweep_to_tracks"),
                  ("sim", "loop_command_ms", "loop_tick_to_command"), ("perception", "sweep_ms", "perception_sweep"),
                  ("perception", "sweep_queued_ms", "perception_queue"), ("planner", "cycle_ms", "planner_cycle"))


def write_run(session: Session, path: Path) -> None:
    """Everything the tables take from one run (`read_run` reads it back), replaced whole so
    that a reader never sees half of it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial")
    partial.write_text(json.dumps(
        {"results": [r.model_dump(mode="json") for r in session.results], "goals": session.goals,
         "sim_s": session.sim_s, "wall_s": session.wall_s, "latency_ms": latency_samples([session]), "cpu_s": session.cpu_s,
         "finished": session.finished, "why": session.why}, indent=1))
    os.replace(partial, path)


def read_run(path: Path) -> Session | None:
    """The run `write_run` wrote at `path` (its latencies come back as the health extras they
    were); None if there is none or it cannot be read."""
    try:
        data = json.loads(path.read_text())
        results = [EpisodeResult.model_validate(r) for r in data["results"]]
        latency = data.get("latency_ms", {})
        health: dict[str, list[dict]] = {}
        for service, key, name in LATENCY_EXTRAS:
            health.setdefault(service, []).extend({key: float(v)} for v in latency.get(name, []))
        return Session(results=results, goals=list(data.get("goals", [])), solve_ms=[float(v) for v in latency.get("control_solve", [])],
                       health=health, cpu_s={str(k): float(v) for k, v in data.get("cpu_s", {}).items()},
                       sim_s=float(data["sim_s"]), wall_s=float(data["wall_s"]),
                       finished=bool(data.get("finished")), why=str(data.get("why", "")))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def earlier_run(out: Path, variant: Variant, trial: int, tasks: list[Task]) -> Session | None:
    """What an earlier run of this variant and trial left in `out` (`--resume`): a run that
    scored every one of `tasks`, or one cut short that scored the first of them in order (the
    rest can be run on from there); None if there is neither."""
    session = read_run(out / "runs" / f"{variant.name}-{trial}" / "episodes.json")
    if session is None:
        return None
    scored, wanted = [r.task_id for r in session.results], [t.id for t in tasks]
    if session.finished:
        return session if sorted(scored) == sorted(wanted) else None
    return session if scored == wanted[:len(scored)] else None


def draw_episodes(session: Session, store: Path, map_file: Path | None, out: Path) -> list[Path]:
    """A PNG per scored episode (`shared.run_picture`): the robot's trail, the target, the goal
    the instruction resolved to, the contacts, the graph's objects as the run left them."""
    from shared.run_picture import RunPicture, draw_run
    from shared.world import load_world

    if not session.results:
        return []
    world = load_world(map_file, synthetic_density=0)
    objects: list[tuple[float, float]] = []
    if store.exists():
        with sqlite3.connect(store) as db:
            if _has_table(db, "nodes"):
                for (data,) in db.execute("SELECT data FROM nodes WHERE kind = 'object'"):
                    p = json.loads(data).get("position") or {}
                    objects.append((float(p.get("x", math.nan)), float(p.get("y", math.nan))))
    goals = {g["index"]: g for g in session.goals}
    written = []
    for r in session.results:
        goal, goal_xy, notes = goals.get(r.index), None, []
        if goal is not None and goal.get("target") is not None:
            x, y, _ = world.frame.to_enu(goal["target"][0], goal["target"][1], 0.0)
            goal_xy = (float(x), float(y))
            notes.append(f"goal: {goal['resolved']!r}" + (f"; planner {goal['planner']['state']}" if "planner" in goal else ""))
        elif goal is not None:
            notes.append(f"no goal: {goal.get('refused')}")
        verdict = "reached" if r.success else ("timed out" if r.timed_out else "missed")
        picture = RunPicture(
            title=f"{r.task_id} ({r.range}): {r.instruction!r}: {verdict}, SPL {r.spl:.2f}, "
                  f"{r.path_length_m:.0f} m for {r.shortest_path_m:.0f} m, {r.collisions} contacts, {r.time_s:.0f} s",
            trail=r.trail, target=r.target_xy, target_label="target", goal=goal_xy, goal_label="goal sent",
            contacts=r.contacts_at, objects=objects, notes=notes)
        written.append(draw_run(out / f"{r.index:03d}-{r.task_id}.png", picture, world))
    return written


# --- the tables ------------------------------------------------------------------------------

def summarise(results: list[dict[str, Any]], ranges: tuple[str, ...] = RANGES) -> dict[str, dict[str, Any]]:
    """Per range: SR and SPL in % (at the paper's 10 m), CC (contacts per episode) and TL (m)
    as means, and the number of episodes; with diagnosed episodes (`diagnosed`) also SR and
    SPL at 3 m, grounding accuracy at 10 m and 3 m, the targets seen in exploration and the
    failures by class. A range without episodes is left out."""
    table = {}
    for name in ranges:
        rows = [r for r in results if r["range"] == name]
        if not rows:
            continue
        table[name] = {"SR": round(100.0 * np.mean([r["success"] for r in rows]), 1),
                       "SPL": round(100.0 * np.mean([r["spl"] for r in rows]), 1),
                       # on the free way, where every episode has it (not in runs before 12-24)
                       **({"SPL_free": round(100.0 * np.mean([r["spl_free"] for r in rows]), 1)}
                          if all(r.get("spl_free") is not None for r in rows) else {}),
                       "CC": round(float(np.mean([r["collisions"] for r in rows])), 2),
                       "TL": round(float(np.mean([r["path_length_m"] for r in rows])), 1),
                       "episodes": len(rows),
                       **(diagnosis.grounding_row(rows) if all("failure" in r for r in rows) else {})}
    return table


def percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p95": None, "samples": 0}
    p50, p95 = np.percentile(values, [50, 95])
    return {"p50": round(float(p50), 2), "p95": round(float(p95), 2), "samples": len(values)}


def latency_samples(sessions: list[Session]) -> dict[str, list[float]]:
    """Per-cycle wall latency, ms, as each service's health reports it, once a second: the
    loop (the simulator's sweep published → control's command and perception's tracks for it
    back) and each of its branches, perception's sweep and how long it waited in perception's
    queue, the planner's cycle; and control's solve, every cycle."""
    def extras(service: str, key: str) -> list[float]:
        return [float(e[key]) for s in sessions for e in s.health.get(service, []) if isinstance(e.get(key), int | float)]

    samples = {name: extras(service, key) for service, key, name in LATENCY_EXTRAS}
    return {**samples, "control_solve": [ms for s in sessions for ms in s.solve_ms]}


def latency_table(sessions: list[Session]) -> dict[str, dict[str, float | None]]:
    """p50 / p95 of each of `latency_samples`."""
    return {name: percentiles(values) for name, values in latency_samples(sessions).items()}


def plot_latencies(samples: dict[str, list[float]], path: Path) -> Path | None:
    """The distribution of each cycle's latency (log-scaled ms), p50 and p95 marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    drawn = {name: values for name, values in samples.items() if values}
    if not drawn:
        return None
    figure, axes = plt.subplots(len(drawn), 1, figsize=(7, 1.8 * len(drawn)), squeeze=False)
    for ax, (name, values) in zip(axes[:, 0], drawn.items(), strict=True):
        data = np.maximum(np.asarray(values, float), 0.05)
        ax.hist(data, bins=np.geomspace(data.min(), data.max() * 1.01 + 1e-9, 40), color="#4c6ef5")
        for q, style in ((50, "-"), (95, "--")):
            ax.axvline(np.percentile(data, q), color="#c92a2a", linestyle=style, label=f"p{q} {np.percentile(data, q):.1f} ms")
        ax.set_xscale("log")
        ax.set_title(f"{name} ({len(data)} samples)", fontsize=9)
        ax.legend(fontsize=7)
    axes[-1, 0].set_xlabel("ms")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


def markdown_table(rows: list[list[Any]], header: list[str]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join("—" if v is None else str(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def failures_text(failures: dict[str, int] | None) -> str | None:
    """`wrong target 2, timeout 1`; "none" when every episode succeeded; None when not diagnosed."""
    if failures is None:
        return None
    return ", ".join(f"{name} {n}" for name, n in failures.items()) or "none"


def write_tables(summary: dict[str, Any], out: Path) -> list[Path]:
    """Markdown, CSV and a PNG per table; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: list[Path] = []
    for table in ("table1", "table3"):
        if not summary.get(table):
            continue
        header = ["variant", "range", "SR %", "SPL %", "SR 3 m %", "SPL 3 m %", "SPL free way %", "CC", "TL m",
                  "grounded ≤10 m %", "grounded ≤3 m %", "targets seen %", "failures", "episodes"]
        rows = [[VARIANTS[v].title if v in VARIANTS else v, r, m["SR"], m["SPL"], m.get("SR_3m"), m.get("SPL_3m"),
                 m.get("SPL_free", ""), m["CC"], m["TL"], m.get("grounding_10m"), m.get("grounding_3m"), m.get("targets_seen"),
                 failures_text(m.get("failures")), m["episodes"]]
                for v, by_range in summary[table].items() for r, m in by_range.items()]
        route = summary.get("exploration_labels", {}).get(table)
        (out / f"{table}.md").write_text((f"Exploration: {route}.\n\n" if route else "") + markdown_table(rows, header) + "\n")
        with (out / f"{table}.csv").open("w", newline="") as f:
            csv.writer(f).writerows([header, *rows])
        figure, axes = plt.subplots(1, 2, figsize=(9, 3.2))
        for ax, metric in zip(axes, ("SR", "SPL"), strict=True):
            variants = list(summary[table])
            ranges = [r for r in RANGES if any(r in summary[table][v] for v in variants)]
            width = 0.8 / max(len(variants), 1)
            for i, v in enumerate(variants):
                ax.bar(np.arange(len(ranges)) + i * width, [summary[table][v].get(r, {}).get(metric, 0) for r in ranges],
                       width, label=VARIANTS[v].title if v in VARIANTS else v)
            ax.set_xticks(np.arange(len(ranges)) + width * (len(variants) - 1) / 2, ranges)
            ax.set_ylim(0, 100)
            ax.set_ylabel(f"{metric} %")
        axes[0].legend(fontsize=7)
        figure.tight_layout()
        figure.savefig(out / f"{table}.png", dpi=110)
        plt.close(figure)
        written += [out / f"{table}.md", out / f"{table}.csv", out / f"{table}.png"]
    if summary.get("by_family"):
        rows = [[VARIANTS[v].title if v in VARIANTS else v, family, m["episodes"], m["SR"], m["grounding_10m"],
                 failures_text(m["failures"])] for v, families in summary["by_family"].items() for family, m in families.items()]
        (out / "families.md").write_text(markdown_table(rows, ["variant", "instruction family", "episodes", "SR %",
                                                               "grounded ≤10 m %", "failures"]) + "\n")
        written.append(out / "families.md")
    if summary.get("table4"):
        rows = [[name, v["p50"], v["p95"], v["samples"]] for name, v in summary["table4"].items()]
        pace = summary.get("pace")
        text = (f"Episodes paced at {pace}x real time at most.\n\n" if pace else
                "Episodes flat out: the simulator keeps every core busy (`--pace 1` for the robot's pace).\n\n")
        text += markdown_table(rows, ["cycle", "p50 ms", "p95 ms", "samples"]) + "\n"
        if cpu := summary.get("cpu_s_per_sim_s"):
            # what bounds the real-time factor on a given machine: cores / the total
            text += "\n" + markdown_table([[name, v] for name, v in cpu.items()], ["service", "CPU s per simulated s"]) + "\n"
            with (out / "cpu.csv").open("w", newline="") as f:
                csv.writer(f).writerows([["service", "cpu_s_per_sim_s"], *cpu.items()])
            written.append(out / "cpu.csv")
        (out / "table4.md").write_text(text)
        with (out / "table4.csv").open("w", newline="") as f:
            csv.writer(f).writerows([["cycle", "p50_ms", "p95_ms", "samples"], *rows])
        figure, ax = plt.subplots(figsize=(6, 3))
        names = [r[0] for r in rows]
        ax.barh(names, [r[2] or 0 for r in rows], label="p95")
        ax.barh(names, [r[1] or 0 for r in rows], label="p50")
        ax.set_xlabel("ms")
        ax.legend()
        figure.tight_layout()
        figure.savefig(out / "table4.png", dpi=110)
        plt.close(figure)
        written += [out / "table4.md", out / "table4.csv", out / "table4.png"]
    if summary.get("ablation"):
        header = ["setting", "goal accuracy %", "TL m (planned)", "TL ratio", "goal off p50 m", "tasks"]
        rows = [[name, v["accuracy"], v["TL"], v["TL_ratio"], v["goal_off_m_p50"], v["tasks"]]
                for name, v in summary["ablation"].items()]
        (out / "ablation.md").write_text(markdown_table(rows, header) + "\n")
        with (out / "ablation.csv").open("w", newline="") as f:
            csv.writer(f).writerows([header, *rows])
        # one panel per parameter: accuracy and TL ratio against its value (the defaults' row
        # is the point at the default value of each)
        from bench.goal_ablation import settings as ablation_settings

        defaults = {"alpha": None, "beta": None, "gamma": None}
        figure, axes = plt.subplots(1, 3, figsize=(10, 3))
        for ax, parameter in zip(axes, defaults, strict=True):
            points = []
            for name, alpha, config in ablation_settings():
                value = {"alpha": alpha, "beta": config.beta, "gamma": config.gamma}[parameter]
                if (name == "defaults" or name.startswith(parameter + "=")) and name in summary["ablation"]:
                    points.append((value, summary["ablation"][name]))
            points.sort(key=lambda p: p[0])
            xs = [p[0] for p in points]
            ax.plot(xs, [p[1]["accuracy"] or 0 for p in points], "o-", color="#1c7ed6", label="goal accuracy %")
            ax.set_ylim(0, 105)
            ax.set_xlabel(parameter)
            twin = ax.twinx()
            twin.plot(xs, [p[1]["TL_ratio"] or 0 for p in points], "s--", color="#e8590c", label="TL ratio")
            twin.set_ylim(0, max([2.0] + [p[1]["TL_ratio"] or 0 for p in points]) * 1.1)
        axes[0].set_ylabel("goal accuracy %")
        twin.set_ylabel("TL / shortest")
        figure.legend(*axes[0].get_legend_handles_labels(), loc="upper left", fontsize=7)
        figure.tight_layout()
        figure.savefig(out / "ablation.png", dpi=110)
        plt.close(figure)
        written += [out / "ablation.md", out / "ablation.csv", out / "ablation.png"]
    return written


# --- the whole run ---------------------------------------------------------------------------

def wall_limit(tasks: list[Task], realtime_factor_floor: float = 0.3) -> float:
    """Wall seconds a session may take: every task's simulated time limit at a slow pace."""
    sim_s = sum(30.0 + 3.0 * (t.shortest_path_m or 150.0) for t in tasks)
    return 300.0 + sim_s / realtime_factor_floor


async def bench(args: argparse.Namespace) -> dict[str, Any]:
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    tasks_file = out / "tasks.json"
    if args.tasks is not None:
        tasks = load_tasks(args.tasks)
        dump_tasks(tasks, tasks_file)
    else:
        per_range = args.per_range or (2 if args.quick else 25)
        log(f"== tasks: {per_range} a range, made for {args.map or 'the default map'} (seed {args.seed})")
        tasks = make_tasks(args.map, per_range, args.seed, tasks_file, args.area_m or None)
    if args.max_tasks:
        tasks = tasks[:args.max_tasks]
        dump_tasks(tasks, tasks_file)
    log(f"== {len(tasks)} tasks: " + ", ".join(f"{r} {sum(t.range == r for t in tasks)}" for r in RANGES))
    variants = [VARIANTS[v] for v in args.variants]
    trials = args.trials or (1 if args.quick else 2)
    baseline_trials = args.baseline_trials or trials

    # the changed world: tasks for what appeared on day 1, which the day-0 exploration cannot
    # have mapped (a wider area: such objects are few)
    changed_file, changed = tasks_file, tasks
    if any(v.table == "table3" for v in variants):
        changed_file = out / "tasks-changed.json"
        if args.changed_tasks is not None:
            changed = load_tasks(args.changed_tasks)
            dump_tasks(changed, changed_file)
        else:
            area = 2 * args.area_m if args.area_m else None
            changed = make_tasks(args.map, args.per_range or (2 if args.quick else 25), args.seed, changed_file, area, 1)
        log(f"== changed world: {len(changed)} tasks for objects new on day 1")
    try:
        plans = {table: exploration_for(args, table_tasks, table) for table, table_tasks in (("table1", tasks), ("table3", changed))}
    except ValueError as exc:
        raise HarnessError(str(exc)) from exc
    log(f"== exploration: {plans['table1'].label}")
    labels = {table: plan.label for table, plan in plans.items()}
    summary: dict[str, Any] = {"table1": {}, "table3": {}, "table4": {}, "ablation": {}, "realtime_factor": None,
                               "tasks": len(tasks), "trials": trials, "baseline_trials": baseline_trials,
                               "seed": args.seed, "exploration": {},
                               "exploration_route": args.explore, "exploration_labels": labels, "by_family": {}, "goals_resolved": {}, "unfinished_sessions": 0,
                               "pace": args.pace}
    misses: list[dict[str, Any]] = []
    sessions: dict[str, list[Session]] = {}
    with PhaseBars() as bars:
        for variant in variants:
            v_file, v_tasks = (changed_file, changed) if variant.table == "table3" else (tasks_file, tasks)
            if not v_tasks:
                log(f"== {variant.name}: no tasks")
                continue
            limit = wall_limit(v_tasks)
            graph, explored = await explore(args.map, v_file, args.seed, variant.graph_env, out, limit, args.cache,
                                            bars, plans[variant.table])
            summary["exploration"][variant.name] = explored
            if variant.name == "causalnav" and args.ablation:
                # the goal each α / β / γ would send the robot to, over this graph (no episodes)
                summary["ablation"] = await goal_ablation.ablation(graph, v_tasks, args.map)
                log("== ablation (goals over the explored graph): " + "; ".join(
                    f"{name} {row['accuracy']}% TL {row['TL']} m" for name, row in summary["ablation"].items()))
            for trial in range(trials if variant.name == "causalnav" else baseline_trials):
                session = earlier_run(out, variant, trial, v_tasks) if args.resume else None
                if session is not None and session.finished:
                    log(f"== {variant.name}, trial {trial + 1}: the finished run in {out / 'runs'} (--resume)")
                else:
                    session = await episodes(variant, trial, graph, args.map, v_file, v_tasks, args.seed, out, limit,
                                               session, bars, args.pace)
                sessions.setdefault(variant.name, []).append(session)
                summary["unfinished_sessions"] += not session.finished
            results = diagnosed(variant, sessions.get(variant.name, []), v_tasks, graph, out)
            misses += [{"variant": variant.name, **r} for r in results if r["failure"]]
            summary[variant.table][variant.name] = summarise(results)
            summary["by_family"][variant.name] = diagnosis.by_family(results)
            goals = [g for s in sessions.get(variant.name, []) for g in s.goals]
            summary["goals_resolved"][variant.name] = {"posted": len(goals), "refused": sum(g["refused"] is not None for g in goals)}
            log(f"== {variant.name}: " + "; ".join(f"{r} SR {m['SR']}% SPL {m['SPL']}% CC {m['CC']} TL {m['TL']} m ({m['episodes']})"
                                                   for r, m in summary[variant.table][variant.name].items()))
            write_failures(misses, out)
            write_summary(summary, sessions, out, started, quiet=True)  # what is done so far, in case the run is cut short
    write_summary(summary, sessions, out, started)
    return summary


def exploration_for(args: argparse.Namespace, tasks: list[Task], table: str) -> Exploration:
    """The exploration before one table's tasks, as the arguments say (see `parse_area`): the
    changed world's tasks are made in twice the area."""
    if args.explore == "past-targets":
        return Exploration(route="past-targets")
    if table == "table3":
        given, area_m = args.changed_tasks is not None, 2 * args.area_m if args.area_m else None
    else:
        given, area_m = args.tasks is not None, args.area_m
    return Exploration(route="coverage", area=parse_area(args.explore_area, tasks, area_m, given), km=args.explore_km,
                       cover_m=args.explore_cover_m)


def diagnosed(variant: Variant, sessions: list[Session], tasks: list[Task], explored: Path, out: Path) -> list[dict[str, Any]]:
    """Every scored episode of a variant with its diagnosis (`bench.diagnosis`), also written to
    each run's `diagnosis.json`. A target counts as seen if the explored graph holds it; in the
    changed world (Table III), whose targets appeared after the exploration, if the run's own
    graph held it by its end (online updates map it, or nothing does)."""
    explored_index = diagnosis.GraphIndex.from_store(explored)
    records = []
    for trial, session in enumerate(sessions):
        work = out / "runs" / f"{variant.name}-{trial}"
        index = explored_index
        if variant.table == "table3" and (work / "graph.sqlite").exists():
            index = diagnosis.GraphIndex.from_store(work / "graph.sqlite")
        rows = diagnosis.diagnose([r.model_dump(mode="json", exclude={"trail", "contacts_at"}) for r in session.results],
                                  session.goals, tasks, index, SUCCESS_RADIUS_M)
        rows = [{**row, "trial": trial} for row in rows]
        work.mkdir(parents=True, exist_ok=True)
        (work / "diagnosis.json").write_text(json.dumps(rows, indent=1))
        records += rows
    return records


def write_failures(misses: list[dict[str, Any]], out: Path) -> Path:
    """Every miss, one row each: what it was asked, what it resolved to, how far from the
    truth, whether the target was seen, and its class."""
    rows = [[m["variant"], m["trial"] + 1, m["task_id"], m["range"], m["instruction"], m["failure"],
             (m["goal"] or {}).get("resolved") or (m["goal"] or {}).get("refused"), m["resolved_off_m"],
             "yes" if m["target_seen"] else "no", round(m["final_distance_m"], 1)] for m in misses]
    header = ["variant", "trial", "task", "range", "instruction", "class", "resolved to", "resolved off m", "target seen",
              "final distance m"]
    path = out / "failures.md"
    path.write_text(markdown_table(rows, header) + "\n")
    return path


def cpu_per_sim_s(sessions: list[Session]) -> dict[str, float]:
    """What the stack costs, whatever the machine's load: each service's CPU seconds (its worker
    processes too) per simulated second, over the sessions that counted them, and their total."""
    counted = [s for s in sessions if s.cpu_s and s.sim_s > 0]
    sim_s = sum(s.sim_s for s in counted)
    if not counted:
        return {}
    services = sorted({name for s in counted for name in s.cpu_s})
    out = {name: round(sum(s.cpu_s.get(name, 0.0) for s in counted) / sim_s, 3) for name in services}
    out["total"] = round(sum(out.values()), 3)
    return out


def write_summary(summary: dict[str, Any], sessions: dict[str, list[Session]], out: Path, started: float,
                  quiet: bool = False) -> None:
    """Table IV, the real-time factor and every table and plot from the sessions so far."""
    timed = [s for name in ("causalnav",) for s in sessions.get(name, [])] or [s for ss in sessions.values() for s in ss]
    summary["table4"] = latency_table(timed)
    figure = plot_latencies(latency_samples(timed), out / "latency.png")
    sim_s, wall_s = sum(s.sim_s for ss in sessions.values() for s in ss), sum(s.wall_s for ss in sessions.values() for s in ss)
    summary["realtime_factor"] = round(sim_s / wall_s, 2) if wall_s > 0 else None
    summary["cpu_s_per_sim_s"] = cpu_per_sim_s([s for ss in sessions.values() for s in ss])
    summary["wall_s"] = round(time.monotonic() - started, 1)
    written = write_tables(summary, out) + ([figure] if figure is not None else [])
    if not quiet and (cpu := summary["cpu_s_per_sim_s"]):
        log("== CPU seconds per simulated second: " + ", ".join(f"{k} {v}" for k, v in cpu.items())
            + f" (on {os.cpu_count()} cores: a real-time factor of {os.cpu_count() / cpu['total']:.1f} at most)")
    if not quiet:
        for path in written:
            log(f"== wrote {path}")
    (out / "summary.json").write_text(json.dumps(summary, indent=1))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.navigation", description=__doc__.split("\n\n")[0])
    parser.add_argument("--map", type=Path, help="OSM PBF or GeoJSON (default: central Helsinki)")
    parser.add_argument("--tasks", type=Path, help="task file (default: made for the map)")
    parser.add_argument("--trials", type=int, help="trials per variant (default 2; 1 with --quick)")
    parser.add_argument("--baseline-trials", type=int,
                        help="trials of every variant but causalnav (default: --trials): CausalNav's spread needs more "
                             "trials than a baseline's difference from it")
    parser.add_argument("--resume", action="store_true",
                        help="reuse the runs in --out that scored every task (one more trial) and run on those "
                             "cut short from the first task they did not score, instead of running them again")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variants", type=lambda s: [v.strip() for v in s.split(",") if v.strip()],
                        help=f"comma-separated, of {', '.join(VARIANTS)} (default: {', '.join(DEFAULT_VARIANTS)}; "
                             "causalnav with --quick)")
    parser.add_argument("--quick", action="store_true", help="2 tasks a range, 1 trial, CausalNav only")
    parser.add_argument("--no-ablation", dest="ablation", action="store_false",
                        help="skip the α / β / γ ablation of the goals (it runs no episodes: seconds)")
    parser.add_argument("--per-range", type=int, help="tasks a range when they are made (default 25; 2 with --quick)")
    parser.add_argument("--max-tasks", type=int, help="run only the first N tasks")
    parser.add_argument("--area-m", type=float, default=150.0,
                        help="made tasks: targets and starts within this many metres of the map's origin, the task "
                             "area the exploration covers (default 150; 0: anywhere)")
    parser.add_argument("--explore", choices=("coverage", "past-targets"), default="coverage",
                        help="the exploration before the tasks: a coverage route over --explore-area that knows "
                             "nothing of the tasks (default), or past every task's target (labelled: it knows them)")
    parser.add_argument("--explore-area",
                        help="coverage: R (metres round the map's origin), R@LAT,LON, a GeoJSON polygon file, "
                             "tasks[+M] (the task file's bounding box grown by M m, default 30) or all (default: "
                             "--area-m + 20 m round the origin, or tasks+30 for a given task file)")
    parser.add_argument("--explore-km", type=float, help="coverage: cut the route at this many km (a large area)")
    parser.add_argument("--explore-cover-m", type=float, default=12.0,
                        help="coverage: an edge is seen when the robot passes within this many metres (default 12)")
    parser.add_argument("--changed-tasks", type=Path,
                        help="tasks for the changed-world table (default: made for objects new on day 1)")
    parser.add_argument("--pace", type=float,
                        help="episodes at most this many times faster than real time (1: the robot's pace, for "
                             "Table IV's latencies without a simulator running flat out beside the stack; default: "
                             "as fast as the stack goes)")
    parser.add_argument("--out", type=Path, default=Path("var/bench/latest"))
    parser.add_argument("--cache", type=Path, default=CACHE, help=f"explored graphs, reused (default {CACHE})")
    args = parser.parse_args(argv)
    args.variants = args.variants or list(QUICK_VARIANTS if args.quick else DEFAULT_VARIANTS)
    unknown = [v for v in args.variants if v not in VARIANTS]
    if unknown:
        parser.error(f"unknown variant(s) {', '.join(unknown)}; variants are {', '.join(VARIANTS)}")
    if args.tasks is not None and not args.tasks.exists():
        parser.error(f"no task file {args.tasks}")
    if args.map is not None and not args.map.exists():
        parser.error(f"no map file {args.map}")
    if args.pace is not None and args.pace <= 0:
        parser.error(f"--pace must be above 0, not {args.pace}")
    if args.explore_km is not None and not 0 < args.explore_km <= 1000:
        parser.error(f"--explore-km must be in (0, 1000], not {args.explore_km}")
    if not 0 < args.explore_cover_m <= 60:
        parser.error(f"--explore-cover-m must be in (0, 60], not {args.explore_cover_m}")
    try:
        summary = asyncio.run(bench(args))
    except HarnessError as exc:
        log(f"== harness error, the run stops (nothing of it is scored as a miss): {exc}")
        print(json.dumps({"error": str(exc), "harness_error": True}))
        return 1
    except RuntimeError as exc:
        log(f"== failed: {exc}")
        print(json.dumps({"error": str(exc)}))
        return 1
    print(json.dumps(summary))
    return 0 if summary["unfinished_sessions"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
