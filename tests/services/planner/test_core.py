"""The planner core: a goal becomes a global plan and local trajectories that the robot can
follow to the goal (reached), a goal off the map fails with a reason, a cancel is a cancel, and
a wall on the way is gone around."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from services.planner.core import Navigator, NavigatorConfig
from services.planner.global_route import GlobalPlanner, MapRouter
from services.planner.local_path import LocalPlannerConfig
from shared.messages import (
    Box3D,
    EgoState,
    EmergencyStop,
    MotionState,
    MoverTrack,
    MoverTracks,
    NavGoal,
    NavState,
    PointCloud,
    Pose,
    StampedBox,
    Vec3,
)
from shared.world import load_world
from tests.campus import CAMPUS, write_campus

LIDAR = np.eye(4)
LIDAR[2, 3] = 0.8  # the LiDAR 0.8 m above the base


@pytest.fixture(scope="module")
def network(tmp_path_factory):
    world = load_world(write_campus(tmp_path_factory.mktemp("campus")), seed=0, synthetic_density=0,
                       origin=(CAMPUS.lat0, CAMPUS.lon0))
    return world.walk_network


def seen_from(points: np.ndarray):
    """A LiDAR that sees these map points from the robot at (x, y) (its frame along the map's axes)."""
    def cloud(x: float, y: float) -> PointCloud:
        return PointCloud(points=(points - np.array([x, y, 0.8])).astype(np.float32))
    return cloud


def navigator(network) -> Navigator:
    return Navigator(NavigatorConfig(), lambda: GlobalPlanner([MapRouter(network)]), LIDAR)


def follow(nav: Navigator, start: tuple[float, float], steps: int = 400, cloud=None):
    """Drive the robot along each new local trajectory (1 s of it per cycle) until it ends."""
    x, y = start
    statuses, plans = [], []
    nav.driven = [(x, y)]
    for n in range(steps):
        nav.on_ego(EgoState(stamp=n * 1.0, pose=Pose(x=x, y=y)))
        if cloud is not None:
            nav.on_cloud(cloud(x, y))
        out = nav.step(n * 1.0)
        statuses.append(out.status)
        if out.plan is not None:
            plans.append(out.plan)
        if out.status.state in (NavState.REACHED, NavState.FAILED, NavState.CANCELLED):
            break
        if out.trajectory is not None:
            k = min(10, len(out.trajectory.states) - 1)
            nav.driven += [tuple(p) for p in out.trajectory.states[1 : k + 1, :2]]
            x, y = out.trajectory.states[k, :2]
    return statuses, plans, (x, y)


def test_a_goal_is_planned_followed_and_reached(network):
    nav = navigator(network)
    nav.on_goal(NavGoal(goal_id="g1", target=Vec3(x=38.0, y=25.0), tolerance_m=2.0))
    statuses, plans, end = follow(nav, (-55.0, -20.0))
    assert statuses[-1].state == NavState.REACHED and statuses[-1].goal_id == "g1"
    assert np.hypot(end[0] - 38.0, end[1] - 25.0) <= 2.0
    (plan,) = plans
    assert plan.source == "road_network" and plan.length_m > 100.0 and plan.waypoints.shape[1] == 3
    remaining = [s.distance_remaining_m for s in statuses if s.state == NavState.NAVIGATING]
    assert remaining[0] > remaining[-1] and all(r >= 0 for r in remaining)


def test_a_goal_off_the_map_fails_with_a_reason_and_a_cancel_cancels(network):
    nav = navigator(network)
    nav.on_goal(NavGoal(goal_id="far", target=Vec3(x=205.0, y=0.0)))  # an isolated footway
    statuses, _, _ = follow(nav, (-55.0, -20.0), steps=3)
    assert statuses[-1].state == NavState.FAILED and "no route" in statuses[-1].reason
    nav.on_goal(NavGoal(goal_id="g2", target=Vec3(x=38.0, y=25.0)))
    nav.on_ego(EgoState(stamp=0.0, pose=Pose(x=-55.0, y=-20.0)))
    assert nav.step(0.0).status.state == NavState.NAVIGATING
    nav.on_goal(NavGoal(goal_id="g2", target=Vec3(x=38.0, y=25.0), cancel=True))
    assert nav.step(1.0).status.state == NavState.CANCELLED


def test_a_wall_across_the_way_is_gone_around(network):
    """A 4 m wall across the walk at x = -40: the LiDAR sees it, the local path avoids it."""
    wall = np.array([(-40.0, y, z) for y in np.arange(-22.0, -18.0, 0.1) for z in np.arange(0.3, 1.5, 0.2)])

    def cloud(x, y):
        T = np.eye(4)
        T[:3, 3] = (x, y, 0.8)
        return PointCloud(points=(wall - T[:3, 3]).astype(np.float32))  # lidar frame = map axes here

    nav = navigator(network)
    nav.on_goal(NavGoal(goal_id="g3", target=Vec3(x=-25.0, y=-20.0), tolerance_m=1.5))
    statuses, _, end = follow(nav, (-55.0, -20.0), cloud=cloud)
    assert statuses[-1].state == NavState.REACHED, statuses[-1]
    driven = np.array(nav.driven)
    gap = np.min(np.hypot(driven[:, None, 0] - wall[None, :, 0], driven[:, None, 1] - wall[None, :, 1]))
    assert gap > 0.3, f"the robot came within {gap:.2f} m of the wall"
    assert np.abs(driven[:, 1] + 20.0).max() > 2.0  # it left the walk's line to pass the wall


def drive(nav: Navigator, start: tuple[float, float], cycles: int, cloud=None, dt: float = 0.1):
    """Cycle at 10 Hz, the robot moving to where its trajectory says it is one dt later."""
    x, y = start
    outs = []
    for n in range(cycles):
        nav.on_ego(EgoState(stamp=n * dt, pose=Pose(x=x, y=y)))
        if cloud is not None:
            nav.on_cloud(cloud(x, y))
        out = nav.step(n * dt)
        outs.append(out)
        if out.trajectory is not None and len(out.trajectory.states) > 1:
            x, y = out.trajectory.states[1, :2]
    return outs, (x, y)


def index_ahead(path: np.ndarray, metres: float) -> int:
    """The index of the point this far along a path."""
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(path, axis=0).T))]
    return int(np.searchsorted(s, metres))


def test_the_local_path_is_kept_while_it_is_free_and_followed(network):
    nav = navigator(network)
    nav.on_goal(NavGoal(goal_id="g4", target=Vec3(x=38.0, y=25.0), tolerance_m=2.0))
    outs, _ = drive(nav, (-55.0, -20.0), 40)
    trajectories = [o.trajectory for o in outs if o.trajectory is not None]
    assert len(trajectories) == 40
    # searched afresh only when little of it is left or it is 2 s old: at most every 2 s here
    assert nav.counts["local_plans"] <= 40 // 20 + 2 and nav.counts["local_resumed"] >= 40 - (40 // 20 + 2)
    for before, after in zip(trajectories[:-1], trajectories[1:], strict=True):
        assert after.times[0] == 0.0 and np.allclose(np.diff(after.times)[:-1], 0.1)
        if after.states.shape[0] < before.states.shape[0]:  # resumed: the same path, less what was driven
            gap = np.hypot(*(before.states[-1, :2] - after.states[-1, :2]))
            assert gap < 1e-9


def test_an_obstacle_on_the_followed_path_makes_a_new_one_around_it(network):
    nav = navigator(network)
    nav.on_goal(NavGoal(goal_id="g5", target=Vec3(x=38.0, y=25.0), tolerance_m=2.0))
    outs, here = drive(nav, (-55.0, -20.0), 3)
    path = outs[-1].trajectory.states[:, :2]
    bx, by = path[index_ahead(path, 3.0)]  # a 1 m box appears 3 m ahead, right on the path being followed
    box = np.array([(bx + dx, by + dy, z) for dx in np.arange(-0.5, 0.51, 0.1) for dy in np.arange(-0.5, 0.51, 0.1)
                    for z in (0.4, 0.8, 1.2)])

    def cloud(x, y):
        return PointCloud(points=(box - (x, y, 0.8)).astype(np.float32))

    plans = nav.counts["local_plans"]
    outs, _ = drive(nav, here, 3, cloud=cloud)
    assert nav.counts["local_plans"] > plans  # the blocked path was dropped and searched anew
    new = outs[-1].trajectory.states[:, :2]
    gap = np.min(np.hypot(new[:, None, 0] - box[None, :, 0], new[:, None, 1] - box[None, :, 1]))
    assert gap > nav.config.local.robot_radius_m


def ring_of_points(x: float, y: float, radius: float, n: int, top: float) -> np.ndarray:
    """LiDAR returns on a vertical ring round (x, y), from 0.3 m up to `top`: a post, or people
    standing round a spot."""
    return np.array([(x + radius * np.cos(a), y + radius * np.sin(a), z)
                     for a in np.linspace(0, 2 * np.pi, n, endpoint=False) for z in np.arange(0.3, top, 0.2)])


def test_a_target_object_standing_on_the_goal_is_reached_not_failed(network):
    """The goal is a bollard on the walk: its LiDAR returns put the route's end, the look-ahead
    point near the goal, inside an obstacle's clearance. Nearer points along the route are
    tried instead, and the robot stops within the tolerance of it."""
    post = ring_of_points(-25.0, -20.0, 0.12, 12, top=1.1)

    # the local searches get 0.2 s, not the service's 0.03 (wall clock): on a busy machine
    # the paths round the post came out crooked and the robot stalled 2.004 m from it
    nav = Navigator(NavigatorConfig(local=LocalPlannerConfig(time_budget_s=0.2)),
                    lambda: GlobalPlanner([MapRouter(network)]), LIDAR)
    nav.on_goal(NavGoal(goal_id="post", target=Vec3(x=-25.0, y=-20.0), tolerance_m=2.0))
    statuses, _, end = follow(nav, (-45.0, -20.0), cloud=seen_from(post))
    assert statuses[-1].state == NavState.REACHED, statuses[-1]
    assert np.hypot(end[0] + 25.0, end[1] + 20.0) <= 2.0 + 1e-6


def test_a_goal_whose_last_metres_are_blocked_is_reached_as_near_as_it_can_be(network):
    """People standing in a ring round the goal: the robot gets within a few metres, no nearer;
    after `stall_s` there the goal counts as reached, with the reason, and it stops."""
    ring = ring_of_points(-25.0, -20.0, 2.5, 90, top=1.5)

    nav = navigator(network)
    nav.on_goal(NavGoal(goal_id="ring", target=Vec3(x=-25.0, y=-20.0), tolerance_m=1.0))
    statuses, _, end = follow(nav, (-45.0, -20.0), cloud=seen_from(ring))
    assert statuses[-1].state == NavState.REACHED, statuses[-1]
    assert "blocked" in statuses[-1].reason
    assert 1.0 < np.hypot(end[0] + 25.0, end[1] + 20.0) <= 8.0


def test_a_goal_that_asks_to_look_around_is_reached_after_one_turn_on_the_spot(network):
    """On arrival: a reference that turns the robot once where it stands (the camera sees what
    is around the target), then reached; once a goal, so the same goal sent again (a better
    match seen meanwhile) is not looked for twice."""
    nav = navigator(network)
    rate = nav.config.look_around_rad_s
    nav.on_goal(NavGoal(goal_id="g1", target=Vec3(x=38.0, y=25.0), tolerance_m=2.0, look_around=True))
    statuses, _, end = follow(nav, (-55.0, -20.0))
    looking = [s for s in statuses if s.reason == "looking around at the goal"]
    assert len(looking) == int(np.ceil(2 * np.pi / rate))  # a cycle a second, for one turn
    assert all(s.state == NavState.NAVIGATING and s.distance_remaining_m == 0.0 for s in looking)
    assert statuses[-1].state == NavState.REACHED and statuses[-1].reason == "looked around"
    assert np.hypot(end[0] - 38.0, end[1] - 25.0) <= 2.0
    # the same goal sent again (a better match, a metre on): looked around there already
    nav.on_goal(NavGoal(goal_id="g1", target=Vec3(x=end[0] + 0.5, y=end[1]), tolerance_m=2.0, look_around=True))
    nav.on_ego(EgoState(stamp=500.0, pose=Pose(x=end[0], y=end[1])))
    assert nav.step(500.0).status.state == NavState.REACHED
    # a new goal here: the turn, as a trajectory on the spot from the robot's heading
    nav.on_goal(NavGoal(goal_id="g2", target=Vec3(x=end[0], y=end[1]), tolerance_m=2.0, look_around=True))
    nav.on_ego(EgoState(stamp=600.0, pose=Pose(x=end[0], y=end[1], yaw=0.3)))
    turn = nav.step(600.0).trajectory.states
    assert np.allclose(turn[:, :2], end) and turn[0, 3] == pytest.approx(0.3)
    assert np.all(np.diff(turn[:, 3]) > 0) and turn[-1, 3] - turn[0, 3] == pytest.approx(2 * np.pi)
    half = nav.step(600.0 + np.pi / rate).trajectory.states  # half way round: half a turn left
    assert half[0, 3] == pytest.approx(0.3 + np.pi) and half[-1, 3] == pytest.approx(0.3 + 2 * np.pi)
    assert nav.step(600.0 + 2 * np.pi / rate).status.state == NavState.REACHED


def test_a_goal_with_places_to_look_goes_to_each_in_turn_then_fails_and_a_better_target_ends_the_search(network):
    """"The X by Y" with no X mapped by Y: at the target (Y's near side) the robot looks round,
    then goes on to each place to look in turn, the goal under way all along; a place it has no
    route to is passed over; after the last it fails with the reason. The same goal sent again
    with the X seen meanwhile (no places to look) is reached there."""
    places = [Vec3(x=-25.0, y=-20.0), Vec3(x=205.0, y=0.0), Vec3(x=-45.0, y=-20.0)]  # 205, 0: an isolated footway
    nav = navigator(network)
    nav.on_goal(NavGoal(goal_id="g1", target=Vec3(x=38.0, y=25.0), tolerance_m=2.0, look_around=True, search=places))
    statuses, plans, end = follow(nav, (-55.0, -20.0), steps=1500)
    assert statuses[-1].state == NavState.FAILED and "nothing that answers the goal" in statuses[-1].reason
    assert "its 3 places to look" in statuses[-1].reason
    assert all(s.state in (NavState.PLANNING, NavState.NAVIGATING) for s in statuses[:-1])
    assert sum(s.reason == "looking around at the goal" for s in statuses) == int(np.ceil(2 * np.pi / nav.config.look_around_rad_s))
    # one plan to the target, one to each place it could reach: it was at each
    ends = [p.waypoints[-1, :2] for p in plans]
    assert len(ends) == 3
    for want, got in zip([(38.0, 25.0), (-25.0, -20.0), (-45.0, -20.0)], ends, strict=True):
        assert np.hypot(got[0] - want[0], got[1] - want[1]) <= 2.0
    assert np.hypot(end[0] + 45.0, end[1] + 20.0) <= 2.0
    assert any("place 1 of 3" in s.reason for s in statuses) and any("no route there" in s.reason for s in statuses)
    assert nav.counts["search_places"] == 3

    # the X seen on the way: the goal sent again to it, without places to look, is reached there
    nav = navigator(network)
    nav.on_goal(NavGoal(goal_id="g2", target=Vec3(x=38.0, y=25.0), tolerance_m=2.0, search=places))
    statuses, _, end = follow(nav, (-55.0, -20.0), steps=20)
    assert statuses[-1].state == NavState.NAVIGATING
    nav.on_goal(NavGoal(goal_id="g2", target=Vec3(x=-25.0, y=-20.0), tolerance_m=2.0))
    statuses, _, end = follow(nav, end, steps=400)
    assert statuses[-1].state == NavState.REACHED and np.hypot(end[0] + 25.0, end[1] + 20.0) <= 2.0


def test_a_place_to_look_that_lies_across_a_building_is_passed_over(network):
    """North of the Library from its south side: 21 m across, 130 m round by the footways. A
    place to look that far round is not looked at; the next one is."""
    nav = navigator(network)
    places = [Vec3(x=15.0, y=18.0), Vec3(x=-25.0, y=-20.0)]
    nav.on_goal(NavGoal(goal_id="g1", target=Vec3(x=15.0, y=-3.0), tolerance_m=2.0, search=places))
    statuses, plans, end = follow(nav, (-55.0, -20.0), steps=1500)
    passed = [s.reason for s in statuses if "m by the way there for" in s.reason]
    way, across = (float(n) for n in re.match(r"(\d+) m by the way there for (\d+) m across", passed[0]).groups())
    assert way > 120.0 and 19.0 <= across <= 25.0 and passed[0].endswith("looking for it at place 2 of 2")
    assert len(plans) == 2 and np.hypot(end[0] + 25.0, end[1] + 20.0) <= 2.0  # the target, then place 2
    assert statuses[-1].state == NavState.FAILED and "its 2 places to look" in statuses[-1].reason


def test_a_goal_without_look_around_is_reached_on_arrival(network):
    nav = navigator(network)
    nav.on_goal(NavGoal(goal_id="g1", target=Vec3(x=38.0, y=25.0), tolerance_m=2.0))
    statuses, _, _ = follow(nav, (-55.0, -20.0))
    assert statuses[-1].state == NavState.REACHED and statuses[-1].reason == ""


def test_near_the_goal_a_blocked_way_is_waited_out_not_planned_around(network):
    """The same ring, 4 m round the goal, at 10 Hz: the local planner fails every cycle once the
    robot is at the ring, ten failures in a second. Far from the goal that means the segment
    is blocked and the route is planned around it; within `near_goal_m` a route round leads
    away, so the robot stays and the stall rule ends the goal there."""
    ring = ring_of_points(-25.0, -20.0, 4.0, 140, top=1.5)
    nav = navigator(network)
    nav.on_goal(NavGoal(goal_id="ring", target=Vec3(x=-25.0, y=-20.0), tolerance_m=1.0))
    outs, end = drive(nav, (-45.0, -20.0), 600, cloud=seen_from(ring))
    states = [o.status.state for o in outs]
    assert NavState.REACHED in states, outs[-1].status
    reached = outs[states.index(NavState.REACHED)].status
    assert "blocked" in reached.reason
    assert nav.counts["local_failures"] >= nav.config.max_local_failures and nav.counts["replans"] == 0
    assert 3.0 < np.hypot(end[0] + 25.0, end[1] + 20.0) <= nav.config.near_goal_m


def parked(x: float, y: float, motion: MotionState, speed: float = 0.0) -> MoverTracks:
    """A 1.0 x 0.6 m mover (a shopping cart) at (x, y) across the walk, as the tracker gives it."""
    box = Box3D(center=Vec3(x=x, y=y, z=0.5), size=Vec3(x=1.0, y=0.6, z=1.0), yaw=0.0)
    return MoverTracks(tracks=[MoverTrack(track_id=7, label="shopping cart", box=box, velocity=Vec3(x=speed),
                                          motion_state=motion)])


@pytest.mark.parametrize("motion, speed, goes_round", [
    (MotionState.QUASI_STATIC, 0.0, True),  # parked: the map leaves its returns out, the grid has it
    (MotionState.UNKNOWN, 0.1, True),  # new, not moving
    (MotionState.UNKNOWN, 1.2, False),  # new, walking: the controller's barriers' business
    (MotionState.DYNAMIC, 0.0, False),  # walking a moment ago: gone by the time the robot is there
])
def test_a_mover_standing_on_the_path_is_gone_round_one_walking_is_left_to_the_controller(network, motion, speed,
                                                                                          goes_round):
    """The planner's map keeps no mover's returns (nothing that moves may leave a trail), so
    a cart parked on the walk was planned through, and the controller's barrier held the
    robot in front of it for as long as it stood there. Standing movers are on each cycle's
    grid: the local path keeps the robot's radius from the cart's box."""
    nav = navigator(network)
    nav.on_goal(NavGoal(goal_id="cart", target=Vec3(x=38.0, y=25.0), tolerance_m=2.0))
    outs, here = drive(nav, (-55.0, -20.0), 3)
    path = outs[-1].trajectory.states[:, :2]
    cx, cy = path[index_ahead(path, 4.0)]  # 4 m ahead, right on the path being followed
    nav.on_movers(parked(cx, cy, motion, speed))
    outs, _ = drive(nav, here, 2)
    new = outs[-1].trajectory.states[:, :2]
    # the footprint's distance to the cart: inside its box it is 0
    along, across = np.abs(new[:, 0] - cx) - 0.5, np.abs(new[:, 1] - cy) - 0.3
    gap = np.hypot(np.maximum(along, 0.0), np.maximum(across, 0.0)).min()
    if goes_round:
        assert gap >= nav.config.local.robot_radius_m + nav.config.standing_margin_m - 0.1, gap
    else:
        assert gap < nav.config.local.robot_radius_m, gap


def test_a_robot_held_where_it_is_plans_round_then_gives_up_with_a_reason(network):
    """A free path every cycle, and the robot does not move (held by something the planner
    does not see): after `progress_timeout_s` the way ahead counts as blocked and the route
    is planned again, `max_replans` times, then the goal fails and says why."""
    config = NavigatorConfig(progress_timeout_s=3.0)
    nav = Navigator(config, lambda: GlobalPlanner([MapRouter(network)]), LIDAR)
    nav.on_goal(NavGoal(goal_id="held", target=Vec3(x=38.0, y=25.0), tolerance_m=2.0))
    outs = []
    for n in range(200):
        nav.on_ego(EgoState(stamp=n * 0.1, pose=Pose(x=-55.0, y=-20.0)))
        outs.append(nav.step(n * 0.1))
        if outs[-1].status.state == NavState.FAILED:
            break
    states = [o.status.state for o in outs]
    assert states[-1] == NavState.FAILED and "no progress for 3 s" in outs[-1].status.reason
    assert nav.counts["no_progress"] == config.max_replans + 1 and nav.counts["replans"] == config.max_replans
    # each stall came after 3 s of trajectories, and each replan sent a new global plan
    assert len(outs) >= (config.max_replans + 1) * 30 and sum(o.plan is not None for o in outs) == config.max_replans + 1
    assert all(o.trajectory is not None for o in outs[:29])


def test_a_robot_that_moves_on_slowly_is_not_taken_for_held(network):
    config = NavigatorConfig(progress_timeout_s=3.0)
    nav = Navigator(config, lambda: GlobalPlanner([MapRouter(network)]), LIDAR)
    nav.on_goal(NavGoal(goal_id="slow", target=Vec3(x=38.0, y=25.0), tolerance_m=2.0))
    x = -55.0
    for n in range(100):  # 0.25 m/s along the walk: 0.5 m every 2 s
        nav.on_ego(EgoState(stamp=n * 0.1, pose=Pose(x=x, y=-20.0)))
        assert nav.step(n * 0.1).status.state == NavState.NAVIGATING
        x += 0.025
    assert nav.counts["no_progress"] == 0 and nav.counts["replans"] == 0


def test_a_robot_meant_to_stand_is_not_taken_for_held(network):
    """The e-stop engaged, or no new ego estimate (perception restarting): the robot stands
    because it should, and the progress clock waits."""
    config = NavigatorConfig(progress_timeout_s=3.0)
    nav = Navigator(config, lambda: GlobalPlanner([MapRouter(network)]), LIDAR)
    nav.on_goal(NavGoal(goal_id="wait", target=Vec3(x=38.0, y=25.0), tolerance_m=2.0))
    nav.on_estop(EmergencyStop(engaged=True, source="test"))
    for n in range(60):
        nav.on_ego(EgoState(stamp=n * 0.1, pose=Pose(x=-55.0, y=-20.0)))
        nav.step(n * 0.1)
    nav.on_estop(EmergencyStop(engaged=False, source="test"))
    for n in range(60, 120):  # the last ego estimate stays at 6 s
        nav.step(n * 0.1)
    assert nav.counts["no_progress"] == 0 and nav.state == NavState.NAVIGATING
    for n in range(120, 160):  # estimates again, the robot still: now it counts
        nav.on_ego(EgoState(stamp=n * 0.1, pose=Pose(x=-55.0, y=-20.0)))
        nav.step(n * 0.1)
    assert nav.counts["no_progress"] == 1


def test_the_trajectory_ends_before_the_lane_of_a_car_coming_and_goes_on_when_it_has_passed(network):
    nav = navigator(network)
    nav.on_goal(NavGoal(goal_id="road", target=Vec3(x=38.0, y=25.0), tolerance_m=2.0))
    outs, here = drive(nav, (-55.0, -20.0), 3)
    path = outs[-1].trajectory.states[:, :2]
    k = index_ahead(path, 4.0)
    crossing = path[k]
    heading = np.arctan2(*(path[k + 1] - path[k - 1])[::-1])
    across = np.array([-np.sin(heading), np.cos(heading)])  # the lane crosses the path 4 m ahead

    def coming(distance_m: float) -> MoverTracks:
        centre = crossing - across * distance_m
        box = Box3D(center=Vec3(x=centre[0], y=centre[1], z=0.75), size=Vec3(x=4.2, y=1.8, z=1.5),
                    yaw=float(np.arctan2(across[1], across[0])))
        return MoverTracks(tracks=[MoverTrack(track_id=9, label="car", box=box, velocity=Vec3(x=8 * across[0], y=8 * across[1]),
                                              motion_state=MotionState.DYNAMIC)])

    nav.on_movers(coming(25.0))  # there in about 3 s, the robot in about 3 s too
    out = nav.step(0.4)
    assert out.status.state == NavState.NAVIGATING and "waiting for a car" in out.status.reason
    end = out.trajectory.states[-1, :2]
    assert np.linalg.norm(end - here) < np.linalg.norm(crossing - here) - 1.5  # short of the lane
    assert nav.counts["traffic_waits"] == 1
    nav.on_movers(coming(-8.0))  # gone by
    out = nav.step(0.5)
    assert "waiting" not in out.status.reason and len(out.trajectory.states) > k


def test_down_a_street_shared_with_cars_the_route_keeps_to_its_side_and_a_block_still_finds_its_way(tmp_path):
    """The residential street B-D is walkable and driven: the plan runs 2.5 m to its right,
    and a way found blocked is blocked on the network's edges, which lie in the road."""
    from services.planner.kerbside import Kerbside, centrelines

    world = load_world(write_campus(tmp_path), seed=0, synthetic_density=0, origin=(CAMPUS.lat0, CAMPUS.lon0))
    kerb = Kerbside(centrelines(world.road_network), [b.footprint for b in world.buildings])
    routers = [MapRouter(world.walk_network)]
    nav = Navigator(NavigatorConfig(), lambda: GlobalPlanner(routers), LIDAR, kerbside=kerb)
    nav.on_goal(NavGoal(goal_id="south", target=Vec3(x=40.0, y=-50.0), tolerance_m=1.0))
    outs, here = drive(nav, (40.0, -21.0), 3)
    plan = next(o.plan for o in outs if o.plan is not None).waypoints[:, :2]
    middle = plan[(plan[:, 1] < -28.0) & (plan[:, 1] > -43.0)]
    assert len(middle) and np.allclose(middle[:, 0], 40.0 - 2.5)  # heading -y: its right is -x
    # blocked between two points of the moved route, 2.5 m off the street's edge
    nav._plan_round(tuple(middle[0]), middle[-1], "a test")
    assert routers[0].network.graph.number_of_edges() == world.walk_network.graph.number_of_edges() - 1


def test_a_car_standing_at_the_end_of_the_street_is_waited_for_before_the_road_and_not_after_it_goes(tmp_path):
    """The walk along y = -20 passes B, where the street B-D meets it; a car that came up the
    street stands 7 m short of B (a junction's stop) and may drive off any moment. The
    trajectory ends before the road, as it does while the car creeps on toward B; once the car
    drives away south, it goes on."""
    from services.planner.kerbside import Kerbside, centrelines

    world = load_world(write_campus(tmp_path), seed=0, synthetic_density=0, origin=(CAMPUS.lat0, CAMPUS.lon0))
    kerb = Kerbside(centrelines(world.road_network), [b.footprint for b in world.buildings])
    nav = Navigator(NavigatorConfig(), lambda: GlobalPlanner([MapRouter(world.walk_network)]), LIDAR, kerbside=kerb)
    nav.on_goal(NavGoal(goal_id="past-b", target=Vec3(x=40.0, y=10.0), tolerance_m=1.0))
    outs, here = drive(nav, (34.0, -20.0), 3)
    assert outs[-1].trajectory.states[-1, 0] > 38.5  # free: the trajectory runs on into the road at B

    def car(y: float, vy: float, motion: MotionState) -> MoverTracks:
        box = Box3D(center=Vec3(x=40.0, y=y, z=0.75), size=Vec3(x=4.2, y=1.8, z=1.5), yaw=math.pi / 2)
        came = [StampedBox(stamp=0.1 * k, box=box.model_copy(update={"center": Vec3(x=40.0, y=y - 4.0 + 0.4 * k, z=0.75)}))
                for k in range(11)]
        return MoverTracks(tracks=[MoverTrack(track_id=4, label="car", box=box, velocity=Vec3(y=vy), history=came,
                                              motion_state=motion)])

    nav.on_movers(car(-27.0, 0.0, MotionState.QUASI_STATIC))
    out = nav.step(0.4)
    assert out.status.reason == "waiting for a car standing in the road to go"
    assert out.trajectory.states[-1, 0] < 40.0 - 1.75  # short of the road
    nav.on_movers(car(-27.0, 1.5, MotionState.DYNAMIC))  # pulling off toward the junction, slowly
    out = nav.step(0.45)
    assert out.status.reason == "waiting for a car creeping in the road at 1.5 m/s"
    assert out.trajectory.states[-1, 0] < 40.0 - 1.75
    nav.on_movers(car(-40.0, -6.0, MotionState.DYNAMIC))  # gone off down the street, away
    out = nav.step(0.5)
    assert "waiting" not in (out.status.reason or "") and out.trajectory.states[-1, 0] > 38.5
