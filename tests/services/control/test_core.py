"""The controller in closed loop with the simulator's unicycle (its speed and acceleration
limits): it tracks a curved reference, crossing pedestrians never get inside the barrier, and
the watchdog stops the robot when the planner goes silent, the ego state is stale, the goal is
over, or the e-stop is pressed, and lets it go again when that is over."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.control.core import Controller, ControllerConfig, footprint_discs, sample_reference
from services.control.mpc import MPCConfig
from services.sim.robot import RobotState, Unicycle
from shared.messages import (
    Box3D,
    EgoState,
    EmergencyStop,
    LocalTrajectory,
    MotionState,
    MoverTrack,
    MoverTracks,
    NavState,
    NavStatus,
    Pose,
    Vec3,
)

DT = 0.1


@pytest.fixture(scope="module")
def controller():
    # without the solve's time budget: its retries run when due on a busy machine as on a
    # quiet one, so each test drives the same way on both
    return Controller(ControllerConfig(mpc=MPCConfig(compile="off", solve_budget_s=10.0, retry_cpu_s=1.0)))


def fresh(controller: Controller) -> Controller:
    """The module's controller (its solver is built once), with its inputs forgotten."""
    return Controller(controller.config, controller.mpc)


def circle_trajectory(stamp: float, radius: float = 6.0, speed: float = 1.0, seconds: float = 40.0) -> LocalTrajectory:
    """A circle through the origin, heading +x there, turning left, as the planner stamps it."""
    times = np.arange(0.0, seconds, DT)
    a = speed * times / radius
    states = np.stack([radius * np.sin(a), radius * (1 - np.cos(a)), np.zeros_like(a), a], axis=1)
    return LocalTrajectory(stamp=stamp, goal_id="g", states=states, times=times)


def line_trajectory(stamp: float, speed: float = 1.2, seconds: float = 20.0) -> LocalTrajectory:
    times = np.arange(0.0, seconds, DT)
    states = np.stack([speed * times, np.zeros_like(times), np.zeros_like(times), np.zeros_like(times)], axis=1)
    return LocalTrajectory(stamp=stamp, goal_id="g", states=states, times=times)


def resent(trajectory: LocalTrajectory, now: float) -> LocalTrajectory:
    """The same reference as the planner sends it again at `now`: what is left of it."""
    t = trajectory.stamp + trajectory.times
    keep = t >= now - 1e-9
    return LocalTrajectory(stamp=now, goal_id=trajectory.goal_id, states=trajectory.states[keep], times=t[keep] - now)


def ego(state: RobotState, stamp: float) -> EgoState:
    return EgoState(stamp=stamp, pose=Pose(x=state.x, y=state.y, yaw=state.yaw))


def pedestrian(track_id: int, x: float, y: float, vx: float, vy: float) -> MoverTrack:
    box = Box3D(center=Vec3(x=x, y=y, z=0.85), size=Vec3(x=0.6, y=0.6, z=1.7))
    return MoverTrack(track_id=track_id, label="person", box=box, velocity=Vec3(x=vx, y=vy),
                      motion_state=MotionState.DYNAMIC)


def test_a_curved_reference_is_tracked_closely(controller):
    ctl = fresh(controller)
    body = Unicycle()
    state = RobotState()
    trajectory = circle_trajectory(0.0)
    errors = []
    for n in range(200):
        now = n * DT
        ctl.on_trajectory(resent(trajectory, now))
        ctl.on_ego(ego(state, now))
        out = ctl.step(now)
        assert out.command.reason == "tracking", out.command.reason
        state = body.step(state, out.command.linear, out.command.angular, DT)
        ref, _ = sample_reference(trajectory, now + DT, 0, DT)
        errors.append(math.hypot(state.x - ref[0, 0], state.y - ref[0, 1]))
    # the reference starts at rest-speed 1 m/s: a second to catch up, then it follows closely
    assert max(errors[20:]) < 0.15, max(errors[20:])
    assert np.mean(errors[20:]) < 0.08


def test_a_turn_on_the_spot_is_turned_on_the_spot(controller):
    """The planner's look around at a goal: a reference that stays put while its heading makes a
    full turn. The robot turns with it and does not wander off."""
    ctl = fresh(controller)
    body = Unicycle()
    state = RobotState(x=3.0, y=-2.0, yaw=0.5)
    times = np.linspace(0.0, 2 * math.pi / 0.4, 16)
    states = np.stack([np.full(16, 3.0), np.full(16, -2.0), np.zeros(16), 0.5 + 0.4 * times], axis=1)
    turn = LocalTrajectory(stamp=0.0, goal_id="g", states=states, times=times)
    turned = 0.0
    for n in range(int(times[-1] / DT)):
        now = n * DT
        ctl.on_trajectory(resent(turn, now))
        ctl.on_ego(ego(state, now))
        out = ctl.step(now)
        before = state.yaw
        state = body.step(state, out.command.linear, out.command.angular, DT)
        turned += math.remainder(state.yaw - before, 2 * math.pi)
        assert math.hypot(state.x - 3.0, state.y + 2.0) < 0.1 and abs(state.v) < 0.1
    assert turned == pytest.approx(2 * math.pi, abs=0.3)


def test_crossing_pedestrians_never_get_inside_the_barrier(controller):
    ctl = fresh(controller)
    config = ctl.config
    body = Unicycle()
    state = RobotState(v=1.0)
    people = [(1, 5.0, -3.0, 0.0, 1.2), (2, 8.0, 3.0, 0.0, -1.0), (3, 10.0, -4.0, 0.3, 1.4),
              (4, 4.0, 2.5, 0.0, -1.3), (5, 13.0, -2.0, -0.2, 0.9)]
    d_safe = config.robot_radius_m + footprint_discs((0, 0), (0.6, 0.6), 0.0)[0][2] + config.safety_margin_m
    trajectory = line_trajectory(0.0)
    closest, reasons = math.inf, set()
    for n in range(150):
        now = n * DT
        where = [(i, x + vx * now, y + vy * now, vx, vy) for i, x, y, vx, vy in people]
        ctl.on_trajectory(resent(trajectory, now))
        ctl.on_ego(ego(state, now))
        ctl.on_movers(MoverTracks(stamp=now, tracks=[pedestrian(*p) for p in where]))
        out = ctl.step(now)
        reasons.add(out.command.reason.split(":")[0])
        state = body.step(state, out.command.linear, out.command.angular, DT)
        for _, x, y, vx, vy in where:  # where they are when the step is over
            closest = min(closest, math.hypot(state.x - (x + vx * DT), state.y - (y + vy * DT)))
    assert closest >= d_safe - 0.02, f"a pedestrian came within {closest:.2f} m (d_safe {d_safe:.2f})"
    assert state.x > 12.0  # and it got on with its way
    assert "tracking" in reasons


def test_without_barriers_the_baseline_tracks_straight_through_a_crossing(controller):
    """The benchmark's "no CBF" variant: movers are not obstacles, so the command is the
    tracking one (a pedestrian crossing in front changes nothing)."""
    config = ControllerConfig(**{**controller.config.__dict__, "barriers": False})
    ctl = Controller(config, controller.mpc)
    ctl.on_trajectory(line_trajectory(0.0))
    ctl.on_ego(ego(RobotState(v=1.0), 0.0))
    ctl.on_movers(MoverTracks(stamp=0.0, tracks=[pedestrian(1, 1.2, -0.5, 0.0, 1.2)]))
    out = ctl.step(0.0)
    assert out.command.reason == "tracking" and len(out.state.obstacles) == 0
    assert out.command.linear > 0.05  # accelerating toward the reference speed, not braking


def test_a_reference_behind_the_robot_is_turned_toward_not_reversed_along(controller):
    """Placed facing west with its path running east: it turns on the spot, then drives on;
    it never backs along the path."""
    ctl = fresh(controller)
    body = Unicycle()
    state = RobotState(yaw=math.pi)
    trajectory = line_trajectory(0.0)
    reasons, speeds = [], []
    for n in range(60):
        now = n * DT
        ctl.on_trajectory(resent(trajectory, now))
        ctl.on_ego(ego(state, now))
        out = ctl.step(now)
        reasons.append(out.command.reason)
        speeds.append(out.command.linear)
        state = body.step(state, out.command.linear, out.command.angular, DT)
    assert reasons[0] == "turning toward the path" and reasons[-1] == "tracking"
    assert min(speeds) > -0.05  # no reversing
    assert abs(math.remainder(state.yaw, 2 * math.pi)) < 0.3 and state.x > 0.5  # facing east, under way


def test_a_robot_placed_elsewhere_restarts_the_solver(controller):
    ctl = fresh(controller)
    ctl.on_trajectory(line_trajectory(0.0))
    ctl.on_ego(ego(RobotState(), 0.0))
    assert ctl.step(0.0).state.solution.ok and ctl.mpc.plan is not None
    ctl.on_ego(ego(RobotState(x=50.0), 0.1))  # relocalised 50 m away
    assert ctl.mpc.plan is None


def test_the_watchdog_stops_a_robot_whose_planner_goes_silent_and_resumes(controller):
    ctl = fresh(controller)
    state = RobotState()
    ctl.on_trajectory(line_trajectory(0.0))
    ctl.on_ego(ego(state, 0.0))
    assert ctl.step(0.0).command.linear > 0.0
    ctl.on_ego(ego(state, 0.5))
    out = ctl.step(0.5)  # the trajectory is 0.5 s old: stale
    assert (out.command.linear, out.command.angular) == (0.0, 0.0) and "stale reference" in out.command.reason
    ctl.on_trajectory(line_trajectory(0.6))
    ctl.on_ego(ego(state, 0.6))
    assert ctl.step(0.6).command.reason == "tracking"  # fresh again: it goes on by itself
    out = ctl.step(1.0)  # no ego state since 0.6 (and the reference is old too)
    assert out.command.linear == 0.0 and "stale" in out.command.reason


def test_an_emergency_stop_holds_until_it_is_released(controller):
    ctl = fresh(controller)
    state = RobotState()
    ctl.on_estop(EmergencyStop(stamp=0.0, source="operator", reason="button"))
    for now in (0.0, 0.1, 0.2):
        ctl.on_trajectory(line_trajectory(now))
        ctl.on_ego(ego(state, now))
        out = ctl.step(now)
        assert out.command.linear == 0.0 and out.command.reason == "emergency stop by operator: button"
    ctl.on_estop(EmergencyStop(stamp=0.3, engaged=False, source="operator"))
    ctl.on_trajectory(line_trajectory(0.3))
    ctl.on_ego(ego(state, 0.3))
    assert ctl.step(0.3).command.reason == "tracking"


def test_a_goal_that_is_over_stops_the_robot(controller):
    ctl = fresh(controller)
    ctl.on_trajectory(line_trajectory(0.0))
    ctl.on_ego(ego(RobotState(), 0.0))
    ctl.on_status(NavStatus(stamp=0.05, goal_id="g", state=NavState.REACHED))
    out = ctl.step(0.1)
    assert out.command.linear == 0.0 and "planner reached" in out.command.reason
    # a new trajectory after the status: a new goal is being navigated
    ctl.on_trajectory(line_trajectory(0.2))
    ctl.on_ego(ego(RobotState(), 0.2))
    assert ctl.step(0.2).command.reason == "tracking"


def test_no_inputs_yet_is_a_reasoned_stop(controller):
    ctl = fresh(controller)
    assert ctl.step(0.0).command.reason == "no reference trajectory yet"
    ctl.on_trajectory(line_trajectory(0.0))
    assert ctl.step(0.0).command.reason == "no ego state yet"


def test_a_car_is_covered_by_discs_along_its_length():
    discs = footprint_discs((10.0, 0.0), (4.5, 1.8), math.pi / 2)  # a car pointing along +y
    assert len(discs) == 3
    assert all(abs(x - 10.0) < 1e-9 for x, _, _ in discs)
    ys = sorted(y for _, y, _ in discs)
    assert ys == pytest.approx([-1.5, 0.0, 1.5])
    # every corner of the footprint is inside some disc
    for cx, cy in ((9.1, -2.25), (10.9, 2.25), (9.1, 2.25), (10.9, -2.25)):
        assert any(math.hypot(cx - x, cy - y) <= r + 1e-9 for x, y, r in discs)


def test_the_nearest_obstacles_to_the_reference_are_kept(controller):
    ctl = fresh(controller)
    m = ctl.config.mpc
    far_off_path = [pedestrian(i, 2.0 + 0.3 * i, 6.0 + 0.1 * i, 0.0, 0.0) for i in range(m.max_obstacles)]
    on_path = [pedestrian(100, 5.0, 0.2, 0.0, 0.0), pedestrian(101, 3.0, -0.3, 0.0, 0.0)]
    ctl.on_movers(MoverTracks(tracks=far_off_path + on_path))
    reference, _ = sample_reference(line_trajectory(0.0), 0.0, m.horizon, m.dt)
    rows = ctl.obstacles(np.zeros(3), reference)
    assert len(rows) == m.max_obstacles
    assert any(np.allclose(r[:2], (5.0, 0.2)) for r in rows) and any(np.allclose(r[:2], (3.0, -0.3)) for r in rows)


def test_the_reference_is_sampled_from_now_and_held_at_its_end():
    trajectory = line_trajectory(10.0, seconds=1.0)  # 1 s of reference, stamped at t = 10
    ref, inputs = sample_reference(trajectory, 10.5, 20, DT)
    assert ref[0, 0] == pytest.approx(0.6) and ref[-1, 0] == pytest.approx(trajectory.states[-1, 0])
    assert inputs[0, 0] == pytest.approx(1.2) and inputs[-1, 0] == pytest.approx(0.0)


def test_a_wall_the_reference_runs_into_stops_the_robot_short_of_it(controller):
    """The planner's reference is wrong (through a wall the LiDAR sees): the static barriers
    from the sweep hold the robot its radius and margin away from it."""
    ctl = fresh(controller)
    config = ctl.config
    wall = np.array([(2.5, y, z) for y in np.arange(-2.0, 2.01, 0.05) for z in (0.5, 1.0, 1.5)])
    body = Unicycle()
    state = RobotState()
    trajectory = line_trajectory(0.0)
    for n in range(60):
        now = n * DT
        ctl.on_trajectory(resent(trajectory, now))
        ctl.on_ego(ego(state, now))
        ctl.on_points(now, wall)
        out = ctl.step(now)
        state = body.step(state, out.command.linear, out.command.angular, DT)
        gap = np.hypot(wall[:, 0] - state.x, wall[:, 1] - state.y).min()
        assert gap >= config.robot_radius_m + config.static_margin_m - 0.02, (n, gap, out.command.reason)
    assert state.x > 1.5 and abs(state.v) < 0.05  # it came up to the wall and stopped there


def test_a_fast_car_out_of_range_now_but_not_within_the_horizon_is_an_obstacle(controller):
    ctl = fresh(controller)
    m = ctl.config.mpc
    reference, _ = sample_reference(line_trajectory(0.0), 0.0, m.horizon, m.dt)

    def car(y: float, vy: float) -> MoverTracks:
        box = Box3D(center=Vec3(x=3.0, y=y, z=0.75), size=Vec3(x=4.2, y=1.8, z=1.5), yaw=math.pi / 2)
        return MoverTracks(tracks=[MoverTrack(track_id=5, label="car", box=box, velocity=Vec3(y=vy),
                                              motion_state=MotionState.DYNAMIC)])

    ctl.on_movers(car(-18.0, 10.0))  # 18 m off, across the robot's way in 1.5 s
    assert len(ctl.obstacles(np.zeros(3), reference)) == 3  # its three discs
    ctl.on_movers(car(-18.0, -10.0))  # as far, driving away
    assert len(ctl.obstacles(np.zeros(3), reference)) == 0
    ctl.on_movers(car(-40.0, 10.0))  # coming, but 4 s off
    assert len(ctl.obstacles(np.zeros(3), reference)) == 0
