"""The planner and the controller in closed loop with the simulator's unicycle, as the bus
joins them (tracks to both, the planner's trajectory to the controller, the command to the
base): a cart parked on the walk is gone round, where the planner's map alone (which keeps no
mover's returns) planned through it and the controller's barrier held the robot in front."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from services.control.core import Controller, ControllerConfig
from services.control.mpc import MPCConfig
from services.planner.core import Navigator, NavigatorConfig
from services.planner.global_route import GlobalPlanner, MapRouter
from services.planner.kerbside import Kerbside, centrelines
from services.planner.traffic import TrafficConfig
from services.sim.robot import RobotState, Unicycle
from shared.messages import (
    Box3D,
    EgoState,
    MotionState,
    MoverTrack,
    MoverTracks,
    NavGoal,
    NavState,
    NavStatus,
    Pose,
    Vec3,
)
from shared.world import load_world
from tests.campus import CAMPUS, write_campus

DT = 0.1
# head on: the walk runs along y = -20, the robot drives +x straight at the cart's middle, where
# the barrier's pull to either side cancels
CART = Box3D(center=Vec3(x=-45.0, y=-20.0, z=0.5), size=Vec3(x=1.0, y=0.6, z=1.0), yaw=0.0)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return load_world(write_campus(tmp_path_factory.mktemp("campus")), seed=0, synthetic_density=0,
                      origin=(CAMPUS.lat0, CAMPUS.lon0))


@pytest.fixture(scope="module")
def network(world):
    return world.walk_network


@pytest.fixture(scope="module")
def solver():
    """The controller's solver without its time budget: the retry from a fresh guess runs when
    it is due and to the end, on a busy machine as on a quiet one, so each loop drives the same
    way on both (with the budget, a loaded machine skipped retries and the robot came to the
    kerb late enough for the car to have passed)."""
    return Controller(ControllerConfig(mpc=MPCConfig(compile="off", solve_budget_s=10.0, retry_cpu_s=1.0))).mpc


def box_gap(x: float, y: float, box: Box3D, radius_m: float) -> float:
    """The robot's disc at (x, y) to a box's footprint (negative: in it)."""
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    dx, dy = x - box.center.x, y - box.center.y
    along, across = abs(c * dx + s * dy) - box.size.x / 2, abs(-s * dx + c * dy) - box.size.y / 2
    return math.hypot(max(along, 0.0), max(across, 0.0)) - radius_m


@dataclass
class Loop:
    status: NavStatus
    end: tuple[float, float]  # where the robot ended
    gap: float  # its least gap to a mover's box (negative: in it)
    plan_gap: float  # the least gap of a published trajectory's points to a mover's box then
    reasons: set[str]  # the planner's status reasons on the way
    path: list[tuple[float, float]]  # where the robot was, each cycle


def closed_loop(network, solver, config: NavigatorConfig, goal: NavGoal, movers: Callable[[float], MoverTracks],
                seconds: float = 40.0, start: tuple[float, float, float] = (-55.0, -20.0, 0.0),
                kerbside: Kerbside | None = None) -> Loop:
    """10 Hz from `start` (x, y, yaw): the planner's step, then the controller's on its newest
    trajectory, then the base; `movers(now)` the tracks both get."""
    nav = Navigator(config, lambda: GlobalPlanner([MapRouter(network)]), np.eye(4), kerbside=kerbside)
    ctl = Controller(ControllerConfig(), solver)
    ctl.mpc.reset()
    body, state = Unicycle(), RobotState(x=start[0], y=start[1], yaw=start[2])
    nav.on_goal(goal)
    status, gaps, plan_gaps, reasons, path = None, [], [math.inf], set(), []
    for n in range(int(seconds / DT)):
        now = n * DT
        ego = EgoState(stamp=now, pose=Pose(x=state.x, y=state.y, yaw=state.yaw))
        tracks = movers(now)
        for service in (nav, ctl):
            service.on_ego(ego)
            service.on_movers(tracks)
        out = nav.step(now)
        status = out.status
        reasons.add(status.reason)
        ctl.on_status(status)
        if out.trajectory is not None:
            ctl.on_trajectory(out.trajectory)
            plan_gaps += [box_gap(x, y, t.box, body.limits.radius_m) for x, y in out.trajectory.states[:, :2]
                          for t in tracks.tracks]
        if status.state == NavState.REACHED:
            break
        command = ctl.step(now).command
        state = body.step(state, command.linear, command.angular, DT)
        path.append((state.x, state.y))
        gaps.append(min(box_gap(state.x, state.y, t.box, body.limits.radius_m) for t in movers(now + DT).tracks))
    return Loop(status, (state.x, state.y), min(gaps), min(plan_gaps), reasons, path)


def run(network, solver, config: NavigatorConfig, seconds: float = 40.0) -> Loop:
    """Past the cart parked head-on on the walk."""
    cart = MoverTracks(tracks=[MoverTrack(track_id=3, label="shopping cart", box=CART,
                                          motion_state=MotionState.QUASI_STATIC)])
    goal = NavGoal(goal_id="past-the-cart", target=Vec3(x=-35.0, y=-20.0), tolerance_m=1.0)
    return closed_loop(network, solver, config, goal, lambda now: cart, seconds)


def test_a_cart_parked_on_the_walk_is_passed_without_touching_it(network, solver):
    loop = run(network, solver, NavigatorConfig())
    assert loop.status.state == NavState.REACHED, loop.status
    assert math.hypot(loop.end[0] + 35.0, loop.end[1] + 20.0) <= 1.0
    assert loop.gap > 0.0, f"the robot touched the cart ({loop.gap:.2f} m)"
    assert loop.plan_gap > 0.0  # planned round it, not only kept off it by the barrier


def test_without_standing_movers_on_the_grid_only_the_barrier_keeps_the_robot_off_the_cart(network, solver):
    """The failure the standing movers on the grid fix: the planner plans through the cart and
    the controller's barrier stops the robot before it. (Whether the controller then finds its
    own way round depends on how much of its solve budget is left for the retry, so on the
    machine's load: not asserted.)"""
    loop = run(network, solver, NavigatorConfig(standing_speed_mps=-1.0), seconds=25.0)
    assert loop.plan_gap < 0.0  # a trajectory through the cart's box
    assert loop.gap > 0.0, f"the robot touched the cart ({loop.gap:.2f} m)"


def cross_a_lane(network, solver, traffic: TrafficConfig) -> tuple[NavState, float, set[str]]:
    """The walk along y = -20 crosses a lane along x = -45, where a car at 8 m/s comes by
    about when the robot would be in it. Returns the end state, the robot's least gap to the
    car's box (negative: in it), and the planner's reasons."""
    def car(now: float) -> MoverTracks:
        box = Box3D(center=Vec3(x=-45.0, y=-90.0 + 8.0 * now, z=0.75), size=Vec3(x=4.2, y=1.8, z=1.5), yaw=math.pi / 2)
        return MoverTracks(stamp=now, tracks=[MoverTrack(track_id=9, label="car", box=box, velocity=Vec3(y=8.0),
                                                         motion_state=MotionState.DYNAMIC)])

    goal = NavGoal(goal_id="across", target=Vec3(x=-35.0, y=-20.0), tolerance_m=1.0)
    loop = closed_loop(network, solver, NavigatorConfig(traffic=traffic), goal, car)
    return loop.status.state, loop.gap, loop.reasons


def test_the_robot_waits_at_the_kerb_for_a_car_and_then_crosses(network, solver):
    state, gap, reasons = cross_a_lane(network, solver, TrafficConfig())
    assert state == NavState.REACHED
    assert gap > 0.3, f"the robot came within {gap:.2f} m of the car"
    assert any(r.startswith("waiting for a car") for r in reasons)


def test_without_waiting_the_barriers_keep_the_car_off_as_they_see_it_coming(network, solver):
    """The controller takes a mover that comes within range over its horizon, not only one in
    range now: seen only 8 m off (less than a second before it is there), the car hit the robot
    in its lane in this test (0.35 m into its box) before either change."""
    state, gap, reasons = cross_a_lane(network, solver, TrafficConfig(enabled=False))
    assert state == NavState.REACHED and gap > 0.0
    assert not any(r.startswith("waiting") for r in reasons)


def test_down_a_street_shared_with_cars_the_robot_keeps_to_its_side_as_a_car_comes_head_on(world, solver):
    """The residential street from (40, -20) to (40, -50) is walked and driven; a car at 6 m/s
    comes up its centreline towards the robot while it walks down it. The route keeps 2.5 m to
    the robot's right: the car passes it by, well clear."""
    def car(now: float) -> MoverTracks:
        box = Box3D(center=Vec3(x=40.0, y=-90.0 + 6.0 * now, z=0.75), size=Vec3(x=4.2, y=1.8, z=1.5), yaw=math.pi / 2)
        return MoverTracks(stamp=now, tracks=[MoverTrack(track_id=9, label="car", box=box, velocity=Vec3(y=6.0),
                                                         motion_state=MotionState.DYNAMIC)])

    kerb = Kerbside(centrelines(world.road_network), [b.footprint for b in world.buildings])
    goal = NavGoal(goal_id="down-the-street", target=Vec3(x=40.0, y=-50.0), tolerance_m=1.0)
    loop = closed_loop(world.walk_network, solver, NavigatorConfig(), goal, car, seconds=45.0,
                       start=(34.0, -20.0, 0.0), kerbside=kerb)
    assert loop.status.state == NavState.REACHED, loop.status
    assert loop.gap > 0.8, f"the robot came within {loop.gap:.2f} m of the car"
    down_the_street = [x for x, y in loop.path if -42.0 < y < -25.0]  # (it eases back to the goal, in the road)
    assert down_the_street and max(down_the_street) < 38.3  # at the side (x 37.5, or farther from the car), not in the lane


def test_in_the_lane_with_a_car_coming_from_behind_the_robot_steps_out_of_its_way(world, solver):
    """Down the same street without the kerbside route (a street too narrow for it, a square
    crossed on the diagonal): the robot walks on the centreline and a car comes from 29 m
    behind it at 6 m/s. It veers out of the car's way and waits there as at a kerb (the
    barriers alone kept it 0.37 to 0.46 m from the car's box in this test, stepping aside only
    when the car was within their two seconds)."""
    def car(now: float) -> MoverTracks:
        box = Box3D(center=Vec3(x=40.0, y=5.0 - 6.0 * now, z=0.75), size=Vec3(x=4.2, y=1.8, z=1.5), yaw=math.pi / 2)
        return MoverTracks(stamp=now, tracks=[MoverTrack(track_id=9, label="car", box=box, velocity=Vec3(y=-6.0),
                                                         motion_state=MotionState.DYNAMIC)])

    goal = NavGoal(goal_id="down-the-street", target=Vec3(x=40.0, y=-50.0), tolerance_m=1.0)
    loop = closed_loop(world.walk_network, solver, NavigatorConfig(), goal, car, seconds=45.0,
                       start=(40.0, -24.0, -math.pi / 2))
    assert loop.status.state == NavState.REACHED, loop.status
    assert "stepping out of the way of a car at 6 m/s" in loop.reasons
    assert loop.gap > 1.0, f"the robot came within {loop.gap:.2f} m of the car"
