"""Shell of the planner service: a goal, the ego state, LiDAR, movers and the graph in; the
global plan, the local reference trajectory and the navigation status out.

    python -m services.planner [--config FILE]

It waits for the map frame and the LiDAR mount (unless configured), loads the offline map's
footpaths, follows the graph (its driven trajectory is the first router), and every
1 / `rate_hz` s of its clock runs one cycle of the pure core (`core.Navigator`) on a worker
thread. Inputs that arrive meanwhile wait in slots on the event loop (the newest sweep, the
newest ego state, every goal) and reach the core between cycles, so it never sees them change
under it.
"""

from __future__ import annotations

import asyncio
import math
import time

from services.planner.config import PlannerSettings
from services.planner.core import Navigator
from services.planner.global_route import (
    Approach,
    GlobalPlanner,
    MapRouter,
    TrajectoryRouter,
    suspect_route,
)
from services.planner.kerbside import Kerbside, centrelines
from services.planner.voxel_map import warm_up
from shared.graph_replica import GraphReplica, follow_graph
from shared.messages import (
    EgoState,
    GlobalPlan,
    LocalTrajectory,
    MoverTracks,
    NavGoal,
    NavState,
    NavStatus,
    PointCloud,
)
from shared.service import Inbox, ServiceContext, frame_and_mount, run
from shared.world import load_world

NAME = "planner"


async def main(ctx: ServiceContext) -> None:
    options = ctx.settings.planner
    keys, bus = ctx.keys, ctx.bus
    identity = await asyncio.to_thread(ctx.expect_map, options.map)  # checked against map/info from now on
    frame, T_base_lidar = await frame_and_mount(ctx, options.map_origin, options.lidar_mount)
    world = await asyncio.to_thread(load_world, options.map, origin=frame, synthetic_density=0)
    network = world.walk_network
    replica = GraphReplica()
    ctx.spawn(follow_graph(bus, keys.graph_deltas, keys.graph_snapshot, replica), "graph replica")

    def make_planner() -> GlobalPlanner:
        return GlobalPlanner([TrajectoryRouter(dict(replica.nodes), list(replica.edges.values())), MapRouter(network)],
                             options.navigator.max_detour, options.navigator.detour_slack_m)

    approach = Approach([b.footprint for b in world.buildings])
    kerbside = Kerbside(centrelines(world.road_network), [b.footprint for b in world.buildings],
                        options.navigator.kerbside)
    nav = Navigator(options.navigator, make_planner, T_base_lidar, approach, kerbside)
    ctx.log.info("map %s: %.0f km of footpaths", identity.describe(),
                 sum(d["length_m"] for _, _, d in network.graph.edges(data=True)) / 1000)
    inbox = Inbox(ctx)
    inbox.follow(keys.nav_goal, NavGoal, "goal", queued=True)  # every goal, in order
    inbox.follow_estops("estop")  # a held robot is not stuck
    for key, kind, slot in ((keys.ego_state, EgoState, "ego"), (keys.lidar, PointCloud, "cloud"),
                            (keys.mover_tracks, MoverTracks, "movers")):
        inbox.follow(key, kind, slot)
    plans = bus.publisher(keys.global_plan, GlobalPlan)
    trajectories = bus.publisher(keys.local_trajectory, LocalTrajectory)
    statuses = bus.publisher(keys.nav_status, NavStatus)
    handlers = {"ego": nav.on_ego, "cloud": nav.on_cloud, "movers": nav.on_movers}
    period = 1.0 / options.rate_hz
    # what the planner decided, in the log: each route (which router, how long), each replan
    # around a blocked way and each goal's end; not every cycle's status
    last_state, replans = None, 0
    waits, waiting = 0, False  # waits at the kerb and steps out of a lane: each logged as it begins
    await asyncio.to_thread(warm_up)  # the map's compiled kernels, before the first sweep
    ctx.mark_ready()
    while True:
        for goal in inbox.take_all("goal"):
            nav.on_goal(goal)
        for estop in inbox.take_all("estop"):
            nav.on_estop(estop)
        for slot, handler in handlers.items():
            if (message := inbox.take(slot)) is not None:
                handler(message)
        t = time.perf_counter()
        out = await asyncio.to_thread(nav.step, ctx.clock.now())
        ctx.health_extra.update({"cycle_ms": round((time.perf_counter() - t) * 1e3, 1), "map_ms": round(nav.last_map_ms, 1),
                                 "state": nav.state.value,
                                 "voxel_regions": nav.map.regions, **nav.counts})
        if out.plan is not None:
            plans.put(out.plan)
            ctx.log.info("goal %s: route of %.0f m over the %s", out.plan.goal_id, out.plan.length_m, out.plan.source)
            if nav.goal is not None and len(out.plan.waypoints):
                start, target = out.plan.waypoints[0], nav.goal.target
                straight = math.hypot(target.x - start[0], target.y - start[1])
                if suspect_route(out.plan.length_m, straight, options.navigator.suspect_route_ratio):
                    ctx.log.warning("goal %s: suspect route: %.0f m for a goal %.0f m away in a straight line (over %.0fx): "
                                    "is every service on the robot's map?", out.plan.goal_id, out.plan.length_m,
                                    straight, options.navigator.suspect_route_ratio)
        # a wait at the kerb, or a step out of a lane, begins
        if nav.counts["traffic_waits"] + nav.counts["lane_exits"] != waits and not waiting:
            ctx.log.info("goal %s: %s", out.status.goal_id, out.status.reason)
        waiting = nav.counts["traffic_waits"] + nav.counts["lane_exits"] != waits
        waits = nav.counts["traffic_waits"] + nav.counts["lane_exits"]
        if nav.counts["replans"] != replans:
            replans = nav.counts["replans"]
            ctx.log.info("goal %s: the way ahead is blocked (%s), planning around it", out.status.goal_id,
                         out.status.reason)
        if out.status.state != last_state:
            last_state = out.status.state
            if last_state in (NavState.REACHED, NavState.FAILED, NavState.CANCELLED):
                ctx.log.info("goal %s %s: %s", out.status.goal_id, last_state.value, out.status.reason or "")
        if out.trajectory is not None:
            trajectories.put(out.trajectory)
        if nav.goal is not None:
            statuses.put(out.status)
        await ctx.clock.sleep(period)


if __name__ == "__main__":
    run(NAME, main, PlannerSettings)
