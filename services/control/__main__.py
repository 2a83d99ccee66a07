"""Shell of the control service: the local reference trajectory, the ego state, mover tracks,
the planner's status and the emergency stop in; `control/cmd` (v, ω) and `control/state` out.

    python -m services.control [--config FILE]

Every 1 / `rate_hz` s of its clock it hands the core (`core.Controller`) what arrived since the
last cycle and publishes the command it returns, so the robot gets a command each cycle even
when nothing arrives: then the watchdog's zero with its reason. In lockstep simulation the
simulator waits for that command before it steps. The NMPC solve runs on a worker thread.

The newest LiDAR sweep, cut to the returns near the robot and put in the map frame with the
newest ego state, gives the core its static barriers once the LiDAR mount is known (from
`control.lidar_mount`, else `sensors/lidar/info`); until then the controller runs on mover
tracks alone.
"""

from __future__ import annotations

import asyncio

import numpy as np

from services.control.config import ControlSettings
from services.control.core import Controller
from shared.geometry import planar_transform, pose_matrix, transform_points
from shared.messages import (
    ControlCommand,
    ControlStatus,
    EgoState,
    LidarInfo,
    LocalTrajectory,
    MoverTracks,
    NavStatus,
    PointCloud,
)
from shared.service import Inbox, ServiceContext, first_message, run

NAME = "control"


async def main(ctx: ServiceContext) -> None:
    options = ctx.settings.control
    keys, bus = ctx.keys, ctx.bus
    controller = Controller(options.controller)
    handlers = {"trajectory": controller.on_trajectory, "ego": controller.on_ego, "movers": controller.on_movers,
                "status": controller.on_status}
    inbox = Inbox(ctx)
    for key, kind, slot in ((keys.local_trajectory, LocalTrajectory, "trajectory"), (keys.ego_state, EgoState, "ego"),
                            (keys.mover_tracks, MoverTracks, "movers"), (keys.nav_status, NavStatus, "status"),
                            (keys.lidar, PointCloud, "cloud")):
        inbox.follow(key, kind, slot)
    inbox.follow_estops("estop")  # every e-stop message counts; a release only from the operator
    mount: dict[str, np.ndarray] = {}
    if options.lidar_mount is not None:
        x, y, z, yaw = options.lidar_mount
        mount["T"] = planar_transform(x, y, yaw, z)
    else:
        lidar_info = bus.subscribe(keys.lidar_info, LidarInfo, queue_size=1)

        async def learn_mount() -> None:
            mount["T"] = np.asarray((await first_message(ctx, lidar_info, "the LiDAR mount")).T_base_lidar)

        ctx.spawn(learn_mount(), "LiDAR mount")
    reach = options.controller.static_range_m + 1.0
    last_ego: EgoState | None = None
    commands = bus.publisher(keys.control_cmd, ControlCommand)
    states = bus.publisher(keys.control_state, ControlStatus)
    period = 1.0 / options.rate_hz
    ctx.mark_ready()
    while True:
        for estop in inbox.take_all("estop"):
            controller.on_estop(estop)
        for slot, handler in handlers.items():
            if (message := inbox.take(slot)) is not None:
                if slot == "ego":
                    last_ego = message
                handler(message)
        cloud = inbox.take("cloud")
        if cloud is not None and last_ego is not None and "T" in mount:
            points = np.asarray(cloud.points, float)
            points = points[np.linalg.norm(points[:, :2], axis=1) <= reach]  # only what is near matters
            controller.on_points(cloud.stamp, transform_points(points, pose_matrix(last_ego.pose) @ mount["T"]))
        now = ctx.clock.now()
        out = await asyncio.to_thread(controller.step, now)
        commands.put(out.command)
        solution = out.state.solution
        states.put(ControlStatus(
            stamp=now, linear=out.command.linear, angular=out.command.angular, reason=out.state.reason,
            stopped=solution is None, solver_ok=None if solution is None else solution.ok,
            solve_ms=None if solution is None else round(solution.solve_ms, 3), obstacles=len(out.state.obstacles),
            min_barrier=None if solution is None or solution.min_barrier == float("inf") else solution.min_barrier))
        ctx.health_extra.update({"reason": out.state.reason, **controller.counts,
                                 "solve_ms": None if solution is None else round(solution.solve_ms, 2)})
        await ctx.clock.sleep(period)


if __name__ == "__main__":
    run(NAME, main, ControlSettings)
