"""The simulator as its own process over the bus: sensors on the robot's keys, truth on the
sim keys, lockstep that waits for each tick's command, episodes scored from a task file."""

from __future__ import annotations

import json
import math
import sys

import pytest

from services.sim.tasks import dump_tasks, parse_tasks
from shared.messages import (
    ClockTick,
    ControlCommand,
    EgoState,
    EpisodeResult,
    Health,
    InitialPose,
    MapInfo,
    MoverTracks,
    NavState,
    NavStatus,
    Phase,
    PointCloud,
    SimPhase,
)
from tests.campus import CAMPUS, campus_file  # noqa: F401  (fixture)
from tests.conftest import free_port, spawn, stop


def sim_env(hub_env: dict[str, str], robot: str, **extra: str) -> dict[str, str]:
    return {
        **hub_env,
        "CAUSALNAV_ROBOT": robot,
        "CAUSALNAV_SIM__PEDESTRIANS": "0",
        "CAUSALNAV_SIM__VEHICLES": "0",
        "CAUSALNAV_SIM__QUASI_STATIC": "0",
        "CAUSALNAV_SIM__SYNTHETIC_DENSITY": "0",
        "CAUSALNAV_SIM__LOCKSTEP_ON": '["control"]',  # no perception here to wait for
        "CAUSALNAV_SIM__LOCKSTEP_WAIT_FOR": "[]",  # the test plays control itself
        **extra,
    }


def east_task(tmp_path, instruction: str, target_x: float):
    """A task file: one small task from (-60, -20) east along the campus walk to (target_x, -20)."""
    (slat, slon, _), (tlat, tlon, _) = CAMPUS.to_wgs84(-60.0, -20.0, 0.0), CAMPUS.to_wgs84(target_x, -20.0, 0.0)
    tasks = parse_tasks([{"id": "east", "instruction": instruction, "range": "small",
                          "start": {"lat": float(slat), "lon": float(slon), "yaw": 0.0},
                          "target": {"lat": float(tlat), "lon": float(tlon)}}])
    return dump_tasks(tasks, tmp_path / "tasks.json")


async def test_lockstep_advances_only_with_commands_and_scores_an_episode(campus_file, tmp_path, hub_env, make_bus):  # noqa: F811
    task_file = east_task(tmp_path, "walk east", -45.0)
    robot = f"sim{free_port()}"
    bus = await make_bus()
    clock = bus.subscribe("causalnav/sim/clock", ClockTick, queue_size=1024)
    lidar = bus.subscribe(f"causalnav/{robot}/sensors/lidar/points", PointCloud, queue_size=1024)
    truth = bus.subscribe("causalnav/sim/truth/robot", EgoState, queue_size=1024)
    episodes = bus.subscribe("causalnav/sim/truth/episode", EpisodeResult)
    cmd = bus.publisher(f"causalnav/{robot}/control/cmd", ControlCommand)
    process = spawn(
        [sys.executable, "-m", "services.sim", "--map", str(campus_file), "--tasks", str(task_file), "--lockstep", "--seed", "3"],
        env=sim_env(hub_env, robot, CAUSALNAV_SIM__CMD_TIMEOUT_S="0.3"),
    )
    try:
        first = (await clock.recv(timeout=60)).message
        assert first.lockstep
        # no command: the tick waits for the timeout, so ticks come slowly
        second = (await clock.recv(timeout=5)).message
        assert second.tick == first.tick + 1
        assert await cmd.wait_for_subscribers(10)
        # drive: answer every tick with a command stamped for it, until the episode is scored
        result = None
        ticks = 0
        x = -60.0
        while result is None and ticks < 400:
            tick = (await clock.recv(timeout=10)).message
            ticks += 1
            if (seen := truth.latest()) is not None:  # the sim's frame has its own origin: go by lat/lon
                x = float(CAMPUS.to_enu(seen.message.lat, seen.message.lon, 0.0)[0])
            forward = 1.0 if x < -47.0 else 0.0
            cmd.put(ControlCommand(stamp=tick.stamp, linear=forward, angular=0.0))
            result = episodes.latest()
        assert result is not None, f"the episode never ended (robot at x={x:.1f})"
        score = result.message
        assert score.task_id == "east" and score.success and score.collisions == 0
        assert score.shortest_path_m == 15.0 or abs(score.shortest_path_m - 15.0) < 0.5
        scan = (await lidar.recv(timeout=5)).message
        assert scan.frame == "lidar" and scan.points.shape[0] > 100
    finally:
        code = stop(process)
    output = process.stdout.read()
    assert code == 0, output
    assert "episode east: success=True" in output
    assert "all episodes done" in output


async def test_lockstep_at_a_capped_pace_never_runs_faster_than_the_cap(campus_file, hub_env, make_bus):  # noqa: F811
    """Answered at once, lockstep goes as fast as the machine; capped at 2x real time a tick
    of 0.1 s takes at least 50 ms of wall time (slower is allowed: a busy machine)."""
    import time

    robot = f"pace{free_port()}"
    bus = await make_bus()
    clock = bus.subscribe("causalnav/sim/clock", ClockTick, queue_size=1024)
    cmd = bus.publisher(f"causalnav/{robot}/control/cmd", ControlCommand)
    process = spawn(
        [sys.executable, "-m", "services.sim", "--map", str(campus_file), "--lockstep", "--seed", "2"],
        env=sim_env(hub_env, robot, CAUSALNAV_SIM__LOCKSTEP_MAX_RTF="2", CAUSALNAV_SIM__CMD_TIMEOUT_S="0.3"),
    )
    try:
        tick = (await clock.recv(timeout=60)).message
        assert await cmd.wait_for_subscribers(10)
        while clock.take_all():  # ticks that timed out before the command's route was up
            pass
        tick = (await clock.recv(timeout=5)).message
        first, started = tick, time.monotonic()
        for _ in range(20):
            cmd.put(ControlCommand(stamp=tick.stamp, linear=0.0, angular=0.0))
            tick = (await clock.recv(timeout=5)).message
        elapsed = time.monotonic() - started
        assert tick.tick == first.tick + 20
        assert tick.stamp - first.stamp == pytest.approx(2.0, abs=1e-6)
        assert elapsed >= 20 * 0.05 * 0.98, f"20 ticks in {elapsed:.2f} s: faster than 2x real time"
    finally:
        code = stop(process)
    assert code == 0, process.stdout.read()


async def test_lockstep_waits_for_the_services_to_be_ready_before_its_first_tick(campus_file, hub_env, make_bus):  # noqa: F811
    robot = f"rdy{free_port()}"
    bus = await make_bus()
    clock = bus.subscribe("causalnav/sim/clock", ClockTick, queue_size=1024)
    map_info = bus.subscribe(f"causalnav/{robot}/map/info", MapInfo, queue_size=64)
    health = bus.publisher(f"causalnav/{robot}/control/health", Health)
    process = spawn(
        [sys.executable, "-m", "services.sim", "--map", str(campus_file), "--lockstep", "--seed", "1"],
        env=sim_env(hub_env, robot, CAUSALNAV_SIM__LOCKSTEP_WAIT_FOR='["control"]', CAUSALNAV_SIM__CMD_TIMEOUT_S="0.1"),
    )

    def report(state: str) -> None:
        health.put(Health(stamp=0.0, robot=robot, service="control", pid=1, uptime_s=1.0, state=state))

    try:
        # the map goes out while it waits (perception and the planner need it to get ready)
        await map_info.recv(timeout=60)
        await map_info.recv(timeout=5)
        report("starting")  # up, not ready: still no tick
        with pytest.raises(TimeoutError):
            await clock.recv(timeout=2.0)
        report("ok")
        first = (await clock.recv(timeout=10)).message
        assert first.tick == 0 and first.lockstep
    finally:
        code = stop(process)
    output = process.stdout.read()
    assert code == 0, output
    assert "waiting for control to be ready" in output and "every service is ready" in output


async def test_lockstep_waits_for_the_planners_cycle_while_a_goal_is_under_way(campus_file, hub_env, make_bus):  # noqa: F811
    """The test plays control (a command every tick) and the planner. While the planner says
    it navigates, tick t + 1 comes only once its status of tick t is out (a slow cycle is
    waited for, not skipped: the controller's trajectory is never stale in lockstep); once the
    goal is reached, or the planner went silent (one wait timed out), ticks do not wait."""
    robot = f"pln{free_port()}"
    bus = await make_bus()
    clock = bus.subscribe("causalnav/sim/clock", ClockTick, queue_size=1024)
    cmd = bus.publisher(f"causalnav/{robot}/control/cmd", ControlCommand)
    status = bus.publisher(f"causalnav/{robot}/planner/status", NavStatus)
    timeout_s = 3.0
    process = spawn(
        [sys.executable, "-m", "services.sim", "--map", str(campus_file), "--lockstep", "--seed", "2"],
        env=sim_env(hub_env, robot, CAUSALNAV_SIM__LOCKSTEP_ON='["control", "planner"]',
                    CAUSALNAV_SIM__CMD_TIMEOUT_S=str(timeout_s)),
    )

    async def tick(within: float = 30.0) -> ClockTick:
        t = (await clock.recv(timeout=within)).message
        cmd.put(ControlCommand(stamp=t.stamp, linear=0.5, angular=0.0))
        return t

    def say(t: ClockTick, state: NavState) -> None:
        status.put(NavStatus(stamp=t.stamp, goal_id="g", state=state))

    try:
        assert await cmd.wait_for_subscribers(60) and await status.wait_for_subscribers(10)
        t = await tick()
        say(t, NavState.NAVIGATING)
        t = await tick()  # the status may come in after this tick began: the next one waits
        for _ in range(4):
            say(t, NavState.NAVIGATING)
            t = await tick()
            # a slow cycle: no tick while this tick's status is not out
            with pytest.raises(TimeoutError):
                await clock.recv(timeout=0.5)
            say(t, NavState.NAVIGATING)
            t = await tick(within=timeout_s / 2)
        say(t, NavState.REACHED)
        t = await tick()
        for _ in range(5):  # the goal is over: no waiting, each tick well within the timeout
            t = await tick(within=timeout_s / 2)
        say(t, NavState.NAVIGATING)
        t = await tick()
        t = await tick()  # silent from here: this tick's wait times out once...
        for _ in range(5):  # ...and then ticks go on without it
            t = await tick(within=timeout_s / 2)
    finally:
        code = stop(process)
    assert code == 0, process.stdout.read()


def test_a_bad_task_file_is_a_clear_error(tmp_path, hub_env):
    bad = tmp_path / "tasks.json"
    bad.write_text(json.dumps([{"id": "x", "instruction": "go"}]))
    process = spawn([sys.executable, "-m", "services.sim", "--tasks", str(bad)], env=sim_env(hub_env, f"b{free_port()}"))
    try:
        output, _ = process.communicate(timeout=60)
    finally:
        stop(process)
    assert process.returncode == 1
    assert "task 'x'" in output and "target" in output


async def _drive_lockstep(campus_file, hub_env, make_bus, seed: int, ticks: int = 30) -> list[tuple]:  # noqa: F811
    robot = f"rep{free_port()}"
    bus = await make_bus()
    clock = bus.subscribe("causalnav/sim/clock", ClockTick, queue_size=1024)
    truth = bus.subscribe("causalnav/sim/truth/robot", EgoState, queue_size=1024)
    agents = bus.subscribe("causalnav/sim/truth/agents", MoverTracks, queue_size=1024)
    cmd = bus.publisher(f"causalnav/{robot}/control/cmd", ControlCommand)
    process = spawn(
        [sys.executable, "-m", "services.sim", "--map", str(campus_file), "--lockstep", "--seed", str(seed)],
        env=sim_env(hub_env, robot, CAUSALNAV_SIM__PEDESTRIANS="3", CAUSALNAV_SIM__CMD_TIMEOUT_S="5"),
    )
    trace = []
    try:
        assert await cmd.wait_for_subscribers(60)
        while len(trace) < ticks:
            tick = (await clock.recv(timeout=30)).message
            if tick.tick > 0:  # the truth of tick t is published right after its clock tick
                pose = (await truth.recv(timeout=10)).message
                crowd = (await agents.recv(timeout=10)).message
                assert pose.stamp == crowd.stamp == tick.stamp
                trace.append((tick.tick, pose.lat, pose.lon, pose.pose.yaw,
                              tuple((t.track_id, t.box.center.x, t.box.center.y) for t in crowd.tracks)))
            cmd.put(ControlCommand(stamp=tick.stamp, linear=1.0, angular=0.2 if tick.tick < 15 else -0.2))
    finally:
        assert stop(process) == 0
    return trace


async def test_lockstep_runs_are_reproducible_from_the_seed(campus_file, hub_env, make_bus):  # noqa: F811
    first = await _drive_lockstep(campus_file, hub_env, make_bus, seed=11)
    second = await _drive_lockstep(campus_file, hub_env, make_bus, seed=11)
    other = await _drive_lockstep(campus_file, hub_env, make_bus, seed=12, ticks=10)
    assert first == second
    assert [t[4] for t in first[:10]] != [t[4] for t in other]  # another seed, another crowd
    assert first[-1][1:3] != first[0][1:3]  # the robot did move


async def test_exploration_drives_past_the_targets_then_the_episode_begins_where_it_starts(campus_file, tmp_path, hub_env, make_bus):  # noqa: F811
    """explore=first: the phase is "exploring" while the autopilot drives past the task's
    target, then "episode" with its instruction; each placement of the robot is announced as
    an initial pose for perception."""
    task_file = east_task(tmp_path, "the east end of the walk", -40.0)
    robot = f"exp{free_port()}"
    bus = await make_bus()
    phases = bus.subscribe("causalnav/sim/truth/phase", SimPhase, queue_size=256)
    poses = bus.subscribe(f"causalnav/{robot}/perception/initial_pose", InitialPose, queue_size=16)
    process = spawn(
        [sys.executable, "-m", "services.sim", "--map", str(campus_file), "--tasks", str(task_file), "--seed", "1"],
        env=sim_env(hub_env, robot, CAUSALNAV_SIM__EXPLORE="first", CAUSALNAV_SIM__EXPLORE_ROUTE="past_targets",
                    CAUSALNAV_SIM__REAL_TIME_FACTOR="20"),
    )
    try:
        seen: list[SimPhase] = []
        while not seen or seen[-1].phase != Phase.EPISODE:
            message = (await phases.recv(timeout=60)).message
            if not seen or message.phase != seen[-1].phase:
                seen.append(message)
        assert [p.phase for p in seen] == [Phase.EXPLORING, Phase.EPISODE]
        episode = seen[-1]
        assert episode.task_id == "east" and episode.instruction == "the east end of the walk" and episode.range == "small"
        assert episode.explored_m > 15.0  # from the start to the target, at least
        # the exploration says how far it will drive in all, for a progress bar
        # (the robot follows it, so it drives about as far: more by its weaving, less by corners)
        assert seen[0].route_m > 15.0 and 0.7 * seen[0].route_m < episode.explored_m < 1.3 * seen[0].route_m + 2.0
        assert episode.route_m == 0.0
        first, second = (await poses.recv(timeout=10)).message, (await poses.recv(timeout=10)).message
        assert second.stamp == pytest.approx(episode.started)
        # the map frame is the sim's own: compare the two placements, both at the task's start
        assert math.hypot(first.pose.x - second.pose.x, first.pose.y - second.pose.y) < 1.0
    finally:
        assert stop(process) == 0


async def test_a_coverage_exploration_needs_no_tasks_and_ends_when_its_area_is_covered(campus_file, hub_env, make_bus):  # noqa: F811
    """explore=only with no task file: the autopilot drives the coverage route of the area (what
    the route planner makes of the map and the area alone), then the phase is done."""
    from services.sim.exploration import ExploreArea, area_polygon, coverage_route
    from shared.world import load_world

    area = ExploreArea(radius_m=45.0)
    world = load_world(campus_file, synthetic_density=0.0)
    planned = coverage_route(world.walk_network.largest_component(),
                             area_polygon(area, lambda lat, lon: world.frame.to_enu(lat, lon, 0.0)), cover_m=10.0)
    robot = f"cov{free_port()}"
    bus = await make_bus()
    phases = bus.subscribe("causalnav/sim/truth/phase", SimPhase, queue_size=256)
    process = spawn(
        [sys.executable, "-m", "services.sim", "--map", str(campus_file), "--seed", "1"],
        env=sim_env(hub_env, robot, CAUSALNAV_SIM__EXPLORE="only", CAUSALNAV_SIM__EXPLORE_AREA=area.model_dump_json(),
                    CAUSALNAV_SIM__EXPLORE_COVER_M="10", CAUSALNAV_SIM__REAL_TIME_FACTOR="30"),
    )
    try:
        seen: list[SimPhase] = []
        while not seen or seen[-1].phase != Phase.DONE:
            message = (await phases.recv(timeout=60)).message
            if not seen or message.phase != seen[-1].phase:
                seen.append(message)
        assert [p.phase for p in seen] == [Phase.EXPLORING, Phase.DONE]
        assert seen[0].count == 0  # no tasks
        assert seen[0].route_m == pytest.approx(planned.length_m, abs=0.1) and planned.seen_fraction == pytest.approx(1.0)
        assert 0.7 * seen[0].route_m < seen[-1].explored_m < 1.3 * seen[0].route_m + 2.0
    finally:
        assert stop(process) == 0


async def test_a_contact_is_logged_with_the_seconds_before_it(campus_file, tmp_path, hub_env, make_bus):  # noqa: F811
    """The test plays control and drives the robot north from the campus walk into the Main
    Hall's wall 10 m ahead: the contact's log line says how it came, a line every 0.5 s of the
    3 s before it, each with the robot's true speed and the command it drove on, with the
    controller's reason."""
    (slat, slon, _), (tlat, tlon, _) = CAMPUS.to_wgs84(-35.0, -20.0, 0.0), CAMPUS.to_wgs84(-55.0, -20.0, 0.0)
    task_file = dump_tasks(parse_tasks([{"id": "wall", "instruction": "into the wall", "range": "small",
                                         "start": {"lat": float(slat), "lon": float(slon), "yaw": math.pi / 2},
                                         "target": {"lat": float(tlat), "lon": float(tlon)}}]), tmp_path / "tasks.json")
    robot = f"wall{free_port()}"
    bus = await make_bus()
    clock = bus.subscribe("causalnav/sim/clock", ClockTick, queue_size=1024)
    cmd = bus.publisher(f"causalnav/{robot}/control/cmd", ControlCommand)
    process = spawn(
        [sys.executable, "-m", "services.sim", "--map", str(campus_file), "--tasks", str(task_file), "--lockstep", "--seed", "3"],
        env=sim_env(hub_env, robot, CAUSALNAV_SIM__CMD_TIMEOUT_S="0.3"),
    )
    try:
        await clock.recv(timeout=60)
        assert await cmd.wait_for_subscribers(10)
        for _ in range(140):  # 14 s: the wall is 10 m off at 1 m/s
            tick = (await clock.recv(timeout=10)).message
            cmd.put(ControlCommand(stamp=tick.stamp, linear=1.0, angular=0.0, reason="the test drives north"))
    finally:
        code = stop(process)
    output = process.stdout.read()
    assert code == 0, output
    assert "contact with building" in output, output[-3000:]
    report = output[output.index("contact with building"):]
    assert "command v 1.00 w 0.00 (the test drives north)\n  how it came, the last 3 s:\n    -3.0 s: robot (" in report
    story = report.split("how it came, the last 3 s:\n")[1].split("\n")[:7]
    assert [line.strip().split(" s:")[0] for line in story] == ["-3.0", "-2.5", "-2.0", "-1.5", "-1.0", "-0.5", "+0.0"]
    assert all("v 1.00 heading 90 deg, command v 1.00 w 0.00 (the test drives north)" in line for line in story[1:])


async def test_with_episode_start_goal_the_robot_waits_for_the_harness_and_the_clock_starts_then(campus_file, tmp_path, hub_env, make_bus):  # noqa: F811
    """A benchmark's episode: the robot is placed and held there (commands or not), the
    episode cannot end while its goal is not posted, however long that takes; once the harness
    says so on sim/episode/goal, the clock starts and the episode is scored from then."""
    from shared.messages import EpisodeGoal

    task_file = east_task(tmp_path, "walk east", -45.0)
    robot = f"sim{free_port()}"
    bus = await make_bus()
    clock = bus.subscribe("causalnav/sim/clock", ClockTick, queue_size=1024)
    truth = bus.subscribe("causalnav/sim/truth/robot", EgoState, queue_size=1024)
    phases = bus.subscribe("causalnav/sim/truth/phase", SimPhase, queue_size=1024)
    episodes = bus.subscribe("causalnav/sim/truth/episode", EpisodeResult)
    cmd = bus.publisher(f"causalnav/{robot}/control/cmd", ControlCommand)
    said = bus.publisher("causalnav/sim/episode/goal", EpisodeGoal)
    process = spawn(
        [sys.executable, "-m", "services.sim", "--map", str(campus_file), "--tasks", str(task_file), "--lockstep"],
        env=sim_env(hub_env, robot, CAUSALNAV_SIM__EPISODE_START="goal", CAUSALNAV_SIM__GIVE_UP_S="2"),
    )
    try:
        await clock.recv(timeout=60)
        assert await cmd.wait_for_subscribers(10) and await said.wait_for_subscribers(10)
        # 60 s of simulated time told to drive east at full speed, with no goal posted: the
        # robot stays where it was placed, and the episode (2 s to give up) does not end
        begun_at = None
        for _ in range(600):
            tick = (await clock.recv(timeout=10)).message
            cmd.put(ControlCommand(stamp=tick.stamp, linear=1.0, angular=0.0))
        assert episodes.latest() is None
        placed = truth.latest().message
        assert abs(float(CAMPUS.to_enu(placed.lat, placed.lon, 0.0)[0]) + 60.0) < 0.2
        waiting = [p.message for p in phases.take_all() if p.message.phase == Phase.EPISODE]
        assert waiting and all(p.waiting_for_goal for p in waiting)
        said.put(EpisodeGoal(stamp=tick.stamp, index=0, task_id="east", goal_id="g1"))
        result, x = None, -60.0
        for _ in range(400):
            tick = (await clock.recv(timeout=10)).message
            if (seen := truth.latest()) is not None:
                x = float(CAMPUS.to_enu(seen.message.lat, seen.message.lon, 0.0)[0])
            cmd.put(ControlCommand(stamp=tick.stamp, linear=1.0 if x < -47.0 else 0.0, angular=0.0))
            for p in phases.take_all():
                if p.message.phase == Phase.EPISODE and not p.message.waiting_for_goal and begun_at is None:
                    begun_at = p.message.stamp
            if (result := episodes.latest()) is not None:
                break
        assert result is not None and result.message.success, x
        assert begun_at is not None and begun_at >= 60.0
        assert result.message.time_s < 30.0  # from the goal, not from the placing 60 s before
    finally:
        code = stop(process)
    output = process.stdout.read()
    assert code == 0, output
    assert "episode east: goal g1; its clock starts" in output
