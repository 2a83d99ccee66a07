"""The planner service as a process: a goal and the ego state in over the bus; a global plan
over the campus footpaths, a 10 Hz local trajectory and the navigation status out; a cancel
is reported as cancelled."""

from __future__ import annotations

import asyncio
import json
import sys

from shared.messages import (
    EgoState,
    GlobalPlan,
    LocalTrajectory,
    NavGoal,
    NavState,
    NavStatus,
    Pose,
    Vec3,
)
from tests.campus import CAMPUS
from tests.conftest import free_port, spawn, stop


async def test_a_goal_becomes_a_plan_a_trajectory_and_a_status(campus_file, hub_env, make_bus):
    robot = f"plan{free_port()}"
    env = {**hub_env, "CAUSALNAV_ROBOT": robot, "CAUSALNAV_PLANNER__MAP": str(campus_file),
           "CAUSALNAV_PLANNER__MAP_ORIGIN": json.dumps([CAMPUS.lat0, CAMPUS.lon0]),
           "CAUSALNAV_PLANNER__LIDAR_MOUNT": "[0, 0, 0.8, 0]"}
    keys = f"causalnav/{robot}"
    bus = await make_bus()
    ego = bus.publisher(f"{keys}/perception/ego", EgoState)
    goal = bus.publisher(f"{keys}/retrieval/goal", NavGoal)
    plans = bus.subscribe(f"{keys}/planner/global_plan", GlobalPlan, queue_size=8)
    trajectories = bus.subscribe(f"{keys}/planner/local_trajectory", LocalTrajectory, queue_size=64)
    statuses = bus.subscribe(f"{keys}/planner/status", NavStatus, queue_size=64)
    planner = spawn([sys.executable, "-m", "services.planner"], env=env)
    try:
        assert await goal.wait_for_subscribers(90)
        for _ in range(5):
            ego.put(EgoState(stamp=0.0, pose=Pose(x=-55.0, y=-20.0)))
            await asyncio.sleep(0.1)
        goal.put(NavGoal(stamp=0.0, goal_id="walk", instruction="to the labs", target=Vec3(x=38.0, y=25.0)))
        plan = (await plans.recv(timeout=20)).message
        assert plan.goal_id == "walk" and plan.source == "road_network" and plan.length_m > 100
        trajectory = (await trajectories.recv(timeout=20)).message
        assert trajectory.goal_id == "walk" and trajectory.states.shape[1] == 4 and len(trajectory.times) > 5
        status = (await statuses.recv(timeout=20)).message
        assert status.goal_id == "walk" and status.state == NavState.NAVIGATING and status.distance_remaining_m > 100
        goal.put(NavGoal(stamp=1.0, goal_id="walk", target=Vec3(x=38.0, y=25.0), cancel=True))
        for _ in range(50):
            status = (await statuses.recv(timeout=10)).message
            if status.state == NavState.CANCELLED:
                break
        assert status.state == NavState.CANCELLED
    finally:
        code = stop(planner)
    assert code == 0, planner.stdout.read()
