"""The planner core: a goal becomes a global plan and local trajectories that the robot can
follow to the goal (reached), a goal off the map fails with a reason, a cancel is a cancel, and
a wall on the way is gone around."""

from __future__ import annotations

import numpy as np
import pytest

from services.planner.core import Navigator, NavigatorConfig
from services.planner.global_route import GlobalPlanner, MapRouter
from shared.messages import EgoState, NavGoal, NavState, PointCloud, Pose, Vec3
from shared.world import load_world
from tests.campus import CAMPUS, write_campus

LIDAR = np.eye(4)
LIDAR[2, 3] = 0.8  # the LiDAR 0.8 m above the base


@pytest.fixture(scope="module")
def network(tmp_path_factory):
    world = load_world(write_campus(tmp_path_factory.mktemp("campus")), seed=0, synthetic_density=0,
                       origin=(CAMPUS.lat0, CAMPUS.lon0))
    return world.walk_network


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
