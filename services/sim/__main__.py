"""Shell of the simulator: the robot driver for everything that runs without a robot.

    python -m services.sim [--map FILE] [--tasks FILE] [--seed N] [--lockstep] [--day D]

Each tick: publish the clock and what the sensors saw (the keys a robot driver publishes),
the ground truth on `causalnav/sim/truth/...`, then take the control command for this tick
and step the world. Real-time mode paces ticks by the wall clock and uses the latest command
(a stale one brakes the robot, as a motor driver's watchdog would). Lockstep mode waits for
the command stamped for this tick, perception's tracks of its sweep and, while the planner
has a goal under way, the planner's status of the tick (its cycle done: a trajectory that is
never late for the controller), or a timeout, counted, so a run is as fast as the stack and
reproducible from its seed. With a task file, tasks run one after another and each is
scored when it ends.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import time
from pathlib import Path
from typing import Any

from services.sim.agents import CrowdConfig
from services.sim.autopilot import follow, route_length, start_state
from services.sim.change import next_day
from services.sim.config import SimSettings
from services.sim.episodes import EpisodePolicy, EpisodeRunner, exploration_route, place_tasks
from services.sim.exploration import area_polygon, coverage_route
from services.sim.recorder import FlightRecorder
from services.sim.scoring import PathMeter, aggregate
from services.sim.tasks import load_tasks
from shared.config import ConfigError
from shared.messages import (
    CameraInfo,
    ClockTick,
    ControlCommand,
    Detections2D,
    EgoState,
    EpisodeGoal,
    EpisodeResult,
    GnssFix,
    Health,
    Image,
    Imu,
    InitialPose,
    LidarInfo,
    MapInfo,
    MoverTracks,
    NavState,
    NavStatus,
    Phase,
    PointCloud,
    Pose,
    SimPhase,
    WheelOdometry,
)
from shared.service import ServiceContext, run

NAME = "sim"
SENSOR_TOPICS = {
    "lidar": PointCloud,
    "camera_detections": Detections2D,
    "camera_image": Image,
    "gnss": GnssFix,
    "imu": Imu,
    "wheel_odometry": WheelOdometry,
}


def build(options: Any) -> tuple[Any, Any, Any]:
    """World, simulation and the episode runner (None without tasks). Slow (seconds): the
    shell runs it off the event loop."""
    from services.sim.core import Simulation, SimulationConfig  # open3d: only where needed
    from shared.world import load_world

    world_seed = options.seed if options.world_seed is None else options.world_seed
    world = load_world(options.map, seed=world_seed, synthetic_density=options.synthetic_density)
    if options.day:
        world, _ = next_day(world, world_seed, options.day, add_density_per_100m=options.new_objects_per_100m)
    config = SimulationConfig(
        dt=options.dt,
        camera_every=options.camera_every,
        camera_images=options.camera_images,
        crowd=CrowdConfig(pedestrians=options.pedestrians, vehicles=options.vehicles, quasi_static=options.quasi_static),
    )
    sim = Simulation(world, config, seed=options.seed)
    policy = EpisodePolicy(give_up_s=options.give_up_s, start_on_goal=options.episode_start == "goal")
    runner = (EpisodeRunner(sim, place_tasks(load_tasks(options.tasks), sim), policy, first=options.first_task)
              if options.tasks else None)
    return world, sim, runner


async def main(ctx: ServiceContext) -> None:
    options = ctx.settings.sim
    keys = ctx.keys
    started = time.monotonic()
    # the map's identity goes out on map/info: every service that loads a map checks its own by it
    identity = await asyncio.to_thread(ctx.expect_map, options.map)
    world, sim, runner = await asyncio.to_thread(build, options)
    ctx.log.info(
        "world %s: %d buildings, %d objects, %.1f km of paths; %d agents; built in %.1f s",
        identity.describe(), len(world.buildings), len(world.objects),
        world.walk_network.total_length_m / 1000, len(sim.crowd.agents), time.monotonic() - started,
    )
    bus = ctx.bus
    # Real time: a late sensor message is better dropped than queued (as a robot's driver
    # would). Lockstep: nothing may be lost, or the run is no longer reproducible. The truth
    # and the scores are never dropped.
    lossless = options.lockstep
    clock_pub = bus.publisher(keys.sim_clock, ClockTick, block_when_congested=True)
    sensor_pubs = {name: bus.publisher(getattr(keys, name), kind, block_when_congested=lossless) for name, kind in SENSOR_TOPICS.items()}
    # what a robot driver publishes as static transforms and map metadata, repeated for
    # late joiners (a service that restarts gets them within `info_period_s`)
    info_pubs = [
        (bus.publisher(keys.camera_info, CameraInfo), sim.camera.info),
        (bus.publisher(keys.lidar_info, LidarInfo), sim.lidar_info),
        (bus.publisher(keys.map_info, MapInfo), lambda stamp: sim.map_info(stamp, identity.sha256)),
    ]
    truth_robot_pub = bus.publisher(keys.sim_truth("robot"), EgoState, block_when_congested=True)
    truth_agents_pub = bus.publisher(keys.sim_truth("agents"), MoverTracks, block_when_congested=True)
    episode_pub = bus.publisher(keys.sim_truth("episode"), EpisodeResult, block_when_congested=True)
    commands = bus.subscribe(keys.control_cmd, ControlCommand, queue_size=16)
    episode_goals = bus.subscribe(keys.sim_episode_goal, EpisodeGoal, queue_size=64)

    phase_pub = bus.publisher(keys.sim_truth("phase"), SimPhase, block_when_congested=True)
    initial_pose_pub = bus.publisher(keys.initial_pose, InitialPose, block_when_congested=True)
    wait_for_tracks = options.lockstep and "perception" in options.lockstep_on
    tracks = bus.subscribe(keys.mover_tracks, MoverTracks, queue_size=64) if wait_for_tracks else None
    planner = (PlannerCycles(bus.subscribe(keys.nav_status, NavStatus, queue_size=64))
               if options.lockstep and "planner" in options.lockstep_on else None)

    def placed() -> None:
        """The robot was put somewhere: perception relocalises there (a teleport is no motion)."""
        state = sim.state
        initial_pose_pub.put(InitialPose(stamp=sim.stamp, pose=Pose(x=state.x, y=state.y, yaw=state.yaw)))

    def next_episode() -> SimPhase:
        task = runner.start_next()
        if task is None:
            ctx.log.info("all episodes done: %s", aggregate(runner.scores))
            return SimPhase(stamp=sim.stamp, phase=Phase.DONE, index=runner.index, count=len(runner.tasks), started=sim.stamp)
        placed()
        ctx.log.info("episode %d/%d: %s (%s)", runner.index + 1, len(runner.tasks), task.task.id, task.task.instruction)
        return SimPhase(stamp=sim.stamp, phase=Phase.EPISODE, index=runner.index, count=len(runner.tasks),
                        task_id=task.task.id, range=task.task.range, instruction=task.task.instruction, started=sim.stamp,
                        waiting_for_goal=not runner.begun)

    def goal_posted() -> SimPhase | None:
        """The harness's word that the current episode's goal is out: its clock starts. Read
        every tick, waiting or not, so that nothing piles up in the queue."""
        for got in episode_goals.take_all():
            said = got.message
            if runner is None or explorer is not None or runner.begun or said.index != runner.index:
                continue  # said again, of an episode before, or with no episode waiting
            runner.begin()
            ctx.log.info("episode %s: goal %s; its clock starts", runner.current.task.id,
                         said.goal_id or f"refused ({said.refused})")
            return phase.model_copy(update={"stamp": sim.stamp, "waiting_for_goal": False})
        return None

    if options.lockstep and options.lockstep_wait_for:
        # what is seen before a service is up is lost to it (the graph would miss the first
        # objects of an exploration): the first tick waits for every service to be ready
        await _wait_until_ready(ctx, options.lockstep_wait_for, options.ready_timeout_s, info_pubs, sim.stamp)
    ctx.mark_ready()
    explorer = None
    explored = PathMeter()
    if options.explore != "off":
        route = await asyncio.to_thread(plan_exploration, options, sim, runner)
        sim.reset_robot(start_state(route))
        placed()
        explorer = follow(sim, route, speed=options.explore_speed_mps)
        count = len(runner.tasks) if runner is not None else 0
        phase = SimPhase(stamp=sim.stamp, phase=Phase.EXPLORING, count=count, started=sim.stamp,
                         route_m=round(route_length(route), 1))
    elif runner is None:
        phase = SimPhase(stamp=sim.stamp, phase=Phase.DRIVING)
    else:
        phase = next_episode()
    phase_pub.put(phase)
    command = ControlCommand(stamp=-1e9, linear=0.0, angular=0.0, reason="none yet")
    # the last seconds, so that a contact is logged with how it came about
    recorder = FlightRecorder(options.contact_history_s)
    seen_tracks: list[MoverTracks | None] = [None]  # perception's newest tracks (lockstep follows them)
    timeouts = 0
    last_info = -1e9
    wall_start = time.monotonic()
    sim_start = sim.stamp
    output = None
    tick_due = time.monotonic()  # lockstep at a capped pace: when the next tick may start
    while True:
        if options.lockstep and options.lockstep_max_rtf is not None:
            # each tick no sooner than dt / cap after the last one (never a burst to catch up)
            await asyncio.sleep(max(0.0, tick_due - time.monotonic()))
            tick_due = time.monotonic() + options.dt / options.lockstep_max_rtf
        stamp = sim.stamp
        clock_pub.put(ClockTick(stamp=stamp, tick=sim.tick, dt=options.dt, lockstep=options.lockstep))
        if output is not None:
            for name, message in output.messages.items():
                sensor_pubs[name].put(message)
            truth_robot_pub.put(output.truth_robot)
            if truth_agents_pub.has_subscribers:  # the whole crowd, for a viewer: built only for one
                truth_agents_pub.put(output.truth_agents)
        if stamp - last_info >= options.info_period_s:
            for publisher, make in info_pubs:
                publisher.put(make(stamp))
            phase_pub.put(phase.model_copy(update={"stamp": stamp, "explored_m": round(explored.length_m, 1)}))
            last_info = stamp

        tracks_back: asyncio.Task[float | None] | None = None
        planner_back: asyncio.Task[bool] | None = None
        if options.lockstep:
            if planner is not None and explorer is None and planner.under_way():
                # the planner's cycle of this tick runs beside the step; the next tick waits for it
                planner_back = asyncio.create_task(planner.cycle_for(stamp, options.cmd_timeout_s))
            waited = time.perf_counter()  # the sweep and this tick's clock were just published
            if tracks is not None and output is not None and "lidar" in output.messages:
                # the next step needs only the command: it runs while perception finishes
                # the sweep, and the next tick waits for both (two cores, not one)
                tracks_back = asyncio.create_task(_tracks_for(tracks, output.messages["lidar"].stamp, options.cmd_timeout_s,
                                                              seen_tracks))
            if explorer is None and "control" in options.lockstep_on:
                command, timed_out = await _command_for(commands, command, stamp, options.cmd_timeout_s)
                timeouts += timed_out
            command_back = time.perf_counter()
        else:
            # pace by deadline: the average rate stays exact even when a step runs long
            due = wall_start + (stamp - sim_start + options.dt) / options.real_time_factor
            await asyncio.sleep(max(0.0, due - time.monotonic()))
            if (latest := commands.latest()) is not None:
                command = latest.message
        if options.lockstep and options.lockstep_max_rtf is not None:
            # paced, there is time to step after the stack has answered: the next sweep's ray
            # cast then stays off the cores the stack's loop runs on, as a robot's sensors would
            if answers := [t for t in (tracks_back, planner_back) if t is not None]:
                await asyncio.wait(answers)
        output = None
        if explorer is not None:
            # the autopilot drives (from the true pose); perception and the graph map what it passes
            output = await asyncio.to_thread(next, explorer, None)
            if output is not None:
                explored.add(sim.state.x, sim.state.y)
            else:
                explorer = None
                ctx.log.info("explored %.0f m in %.0f s of simulated time", explored.length_m, sim.stamp - phase.started)
                if options.explore == "only" or runner is None:
                    phase = SimPhase(stamp=sim.stamp, phase=Phase.DONE if options.explore == "only" else Phase.DRIVING,
                                     count=len(runner.tasks) if runner is not None else 0, started=sim.stamp)
                    runner = None
                else:
                    phase = next_episode()
                phase = phase.model_copy(update={"explored_m": round(explored.length_m, 1)})
                phase_pub.put(phase)
        if (begun := goal_posted()) is not None:
            phase = begun
            phase_pub.put(phase)
        if output is None:
            fresh = stamp - command.stamp <= options.cmd_stale_s
            held = runner is not None and explorer is None and not runner.begun  # no goal given yet
            go = fresh and not held
            output = await asyncio.to_thread(sim.step, command.linear if go else 0.0, command.angular if go else 0.0)
            driven = ((command.linear, command.angular, command.reason) if go else
                      (0.0, 0.0, "held: the episode's goal is not posted yet" if held else "no fresh command"))
        else:
            driven = (sim.state.v, sim.state.omega, "the exploration's autopilot")
        recorder.record(sim.stamp, sim.state, driven, sim.crowd.agents, seen_tracks[0],
                        planner.last if planner is not None else None)

        for obstacle in sorted(output.new_contacts, key=repr):
            story = "\n    ".join(recorder.story(obstacle, what=sim.describe(obstacle)))
            # what drove the robot into it: the command of this tick (the autopilot's while exploring)
            ctx.log.warning("contact with %s; command v %.2f w %.2f (%s)\n  how it came, the last %.0f s:\n    %s",
                            sim.contact_report(obstacle), driven[0], driven[1], driven[2] or "tracking",
                            recorder.seconds, story)
        if options.lockstep:
            arrived = command_back if tracks_back is None else await tracks_back
            timeouts += arrived is None
            if planner_back is not None:
                timeouts += not await planner_back
            # the stack's loop: from the sweep published to its tracks and the tick's command back
            ctx.health_extra["loop_ms"] = round((max(command_back, arrived or time.perf_counter()) - waited) * 1e3, 2)
            # its two branches: which of them the loop waits for
            ctx.health_extra["loop_command_ms"] = round((command_back - waited) * 1e3, 2)
            if arrived is not None and tracks_back is not None:
                ctx.health_extra["loop_tracks_ms"] = round((arrived - waited) * 1e3, 2)
        ctx.health_extra.update(
            sim_time=round(sim.stamp, 3), tick=sim.tick, lockstep_timeouts=timeouts, phase=phase.phase.value,
            tick_ms=round(output.timings_ms["tick_ms"], 2), contacts=sim.contacts.count,
        )
        if runner is not None and explorer is None and (score := runner.after_step()) is not None:
            task = runner.current
            episode_pub.put(EpisodeResult(stamp=sim.stamp, index=runner.index, instruction=task.task.instruction, **score.model_dump(exclude={"stopped"})))
            ctx.log.info("episode %s: success=%s SPL=%.2f TL=%.1f m CC=%d in %.1f s", score.task_id, score.success, score.spl, score.path_length_m, score.collisions, score.time_s)
            phase = next_episode()
            phase_pub.put(phase)
            if phase.phase == Phase.DONE:
                runner = None


def plan_exploration(options: Any, sim: Any, runner: EpisodeRunner | None):
    """The exploration's route: over the walking network of the configured area (the default,
    blind to the tasks), or past every task's target (`past_targets`, which needs the tasks)."""
    import logging

    log = logging.getLogger(NAME)
    walk = sim.world.walk_network.largest_component()
    if options.explore_route == "past_targets":
        if runner is None:
            raise ConfigError("sim.explore_route past_targets needs a task file (sim.tasks)")
        route = exploration_route(walk, runner.tasks)
        log.info("exploring: %.0f m past %d targets before the tasks (the route knows the tasks)",
                 route_length(route), len(runner.tasks))
        return route
    area = area_polygon(options.explore_area, lambda lat, lon: sim.world.frame.to_enu(lat, lon, 0.0),
                        bounds=sim.world.bounds)
    max_m = options.explore_km * 1000.0 if options.explore_km is not None else None
    plan = coverage_route(walk, area, cover_m=options.explore_cover_m, max_m=max_m)
    if len(plan.points) < 2:
        raise ConfigError(f"sim.explore_area ({options.explore_area.describe()}) holds no walkable edge of the map")
    log.info("exploring %s: a %.0f m coverage route over %.0f m of walkable edges (%.0f %% of them within %.0f m%s)",
             options.explore_area.describe(), plan.length_m, plan.edges_m, 100 * plan.seen_fraction, plan.cover_m,
             f", cut at {options.explore_km} km" if plan.capped else "")
    return plan.points


async def _wait_until_ready(ctx: ServiceContext, services: list[str], timeout: float, info_pubs: list,
                            stamp: float) -> None:
    """Until each of `services` says "ok" in its health, or `timeout` wall seconds. The map and
    sensor info go out meanwhile: perception and the planner need them to get ready."""
    waiting = set(services)
    ctx.log.info("lockstep: waiting for %s to be ready", ", ".join(sorted(waiting)))
    health = ctx.bus.subscribe(ctx.keys.all_health, Health, queue_size=256)
    deadline = time.monotonic() + timeout
    last_info = -1e9
    try:
        while waiting and (left := deadline - time.monotonic()) > 0:
            if time.monotonic() - last_info >= 1.0:
                for publisher, make in info_pubs:
                    publisher.put(make(stamp))
                last_info = time.monotonic()
            with contextlib.suppress(TimeoutError):
                got = await health.recv(timeout=min(left, 0.5))
                if got.message.robot == ctx.keys.robot and got.message.state == "ok":
                    waiting.discard(got.message.service)
    finally:
        health.close()
    if waiting:
        ctx.log.warning("lockstep: starting without %s (not ready after %.0f s)", ", ".join(sorted(waiting)), timeout)
    else:
        ctx.log.info("lockstep: every service is ready")


async def _tracks_for(tracks: Any, stamp: float, timeout: float, newest: list | None = None) -> float | None:
    """Lockstep: wait until perception has published its tracks of the sweep stamped `stamp`
    (it has registered the sweep: the ego estimate is up to date). The `perf_counter` time
    they came, or None on timeout; each message received is put in `newest[0]`."""
    deadline = time.monotonic() + timeout
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return None
        try:
            got = await tracks.recv(timeout=remaining)
        except (TimeoutError, StopAsyncIteration):  # or the bus closed under it: the simulator is stopping
            return None
        if newest is not None:
            newest[0] = got.message
        if got.message.stamp >= stamp - 1e-6:
            return time.perf_counter()


class PlannerCycles:
    """Lockstep with the planner: its status of each tick (it publishes one a cycle while it
    has a goal) says that cycle is done. Waited for only while a goal is under way (planning
    or navigating): idle, or gone (a wait timed out: a planner killed mid-mission), the
    simulator does not wait until a status comes again."""

    def __init__(self, statuses: Any) -> None:
        self.statuses = statuses
        self.last: NavStatus | None = None
        self.gone = False

    def under_way(self) -> bool:
        for got in self.statuses.take_all():
            self.last, self.gone = got.message, False
        return (not self.gone and self.last is not None
                and self.last.state in (NavState.PLANNING, NavState.NAVIGATING))

    async def cycle_for(self, stamp: float, timeout: float) -> bool:
        """Wait for the status stamped at or after `stamp`; False on timeout."""
        deadline = time.monotonic() + timeout
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                got = await self.statuses.recv(timeout=remaining)
            except TimeoutError:
                break
            self.last = got.message
            if got.message.stamp >= stamp - 1e-6:
                return True
        self.gone = True
        return False


async def _command_for(commands: Any, last: ControlCommand, stamp: float, timeout: float) -> tuple[ControlCommand, bool]:
    """Lockstep: the newest command stamped at or after this tick, or the last one on timeout."""
    deadline = time.monotonic() + timeout
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return last, True
        try:
            got = await commands.recv(timeout=remaining)
        except TimeoutError:
            return last, True
        last = got.message
        if last.stamp >= stamp - 1e-9:
            return last, False


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", type=Path, help="OSM PBF or GeoJSON map (default: central Helsinki)")
    parser.add_argument("--tasks", type=Path, help="task file, JSON or YAML")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--day", type=int, help="day n of the world (long-term change)")
    parser.add_argument("--lockstep", action="store_true", default=None, help="wait for each tick's command")


def overrides(args: argparse.Namespace) -> dict[str, Any]:
    given = {k: v for k, v in (("tasks", args.tasks), ("seed", args.seed), ("day", args.day), ("lockstep", args.lockstep)) if v is not None}
    # the map is the one every service reads, not the simulator's own
    return {**({"sim": given} if given else {}), **({"map": args.map} if args.map is not None else {})}


if __name__ == "__main__":
    run(NAME, main, SimSettings, add_arguments=add_arguments, overrides=overrides)
