"""Shell of the perception service: sensor keys in, ego state, mover tracks and objects out.

    python -m services.perception [--config FILE]

It waits for the map frame's origin (`map/info`) and the LiDAR's mount (`sensors/lidar/info`)
unless the configuration gives them, then feeds every sensor message, in arrival order, to
the pure core (`pipeline.Perception`) on a worker thread, and publishes what comes back.
Detections come from the bus (the simulator, or any external detector) or from YOLO-World
run here on camera images, as `perception.detector.backend` says; a backend that cannot run
(no weights configured, ultralytics missing) stops the service with a configuration error
that says what to do.
"""

from __future__ import annotations

import asyncio
import time

from services.perception.config import PerceptionSettings
from services.perception.detectors import make_detector
from services.perception.pipeline import Perception
from shared.aio import ArrivalQueue
from shared.messages import (
    CameraInfo,
    Detections2D,
    EgoState,
    GnssFix,
    Image,
    Imu,
    InitialPose,
    MoverTracks,
    ObjectObservations,
    PointCloud,
    WheelOdometry,
)
from shared.service import ServiceContext, frame_and_mount, run

NAME = "perception"
# ample for a burst; whether stale sweeps are dropped is `perception.keep_up`
QUEUE = 64


async def main(ctx: ServiceContext) -> None:
    options = ctx.settings.perception
    keys, bus = ctx.keys, ctx.bus
    detector = make_detector(options.detector)  # fails here, clearly, if it cannot run

    frame, T_base_lidar = await frame_and_mount(ctx, options.map_origin, options.lidar_mount)
    core = Perception(options, frame, T_base_lidar, timer=time.perf_counter)
    ctx.log.info("map frame at %.6f, %.6f; LiDAR %.2f m above the base; detector %s",
                 frame.lat0, frame.lon0, T_base_lidar[2, 3], options.detector.backend)

    publishers = {
        EgoState: bus.publisher(keys.ego_state, EgoState),
        MoverTracks: bus.publisher(keys.mover_tracks, MoverTracks),
        ObjectObservations: bus.publisher(keys.object_observations, ObjectObservations),
    }
    if detector.needs_image:
        def on_image(image: Image) -> list:
            return core.on_detections(detector.detect(image))
        camera = (keys.camera_image, Image, on_image)
    else:
        def on_detections(message: Detections2D) -> list:
            return core.on_detections(detector.detect(message))
        camera = (keys.camera_detections, Detections2D, on_detections)
    # (key, type, handler, heavy): a heavy input that waited while a newer one came is
    # replaced by it when `keep_up` (real time); the light ones are always all taken
    inputs = [
        (keys.lidar, PointCloud, core.on_cloud, True),
        (*camera, True),
        (keys.gnss, GnssFix, core.on_gnss, False),
        (keys.imu, Imu, core.on_imu, False),
        (keys.wheel_odometry, WheelOdometry, core.on_odometry, False),
        (keys.camera_info, CameraInfo, lambda info: core.on_camera_info(info) or [], False),
        (keys.initial_pose, InitialPose, core.on_initial_pose, False),
    ]
    handlers = {key: handler for key, _, handler, _ in inputs}
    inbox = ArrivalQueue()

    async def pump(key: str, kind: type, heavy: bool) -> None:
        async for received in bus.subscribe(key, kind, queue_size=QUEUE):
            inbox.put(key, received, newest_only=heavy and options.keep_up)

    for key, kind, _, heavy in inputs:
        ctx.spawn(pump(key, kind, heavy), f"pump {key}")
    ctx.mark_ready()

    # One worker: the core sees messages one at a time, in arrival order, off the event loop
    # (a sweep takes tens of milliseconds; health and liveliness must not wait for it).
    try:
        while True:
            key, received = await inbox.get()
            message = received.message
            started = time.perf_counter()
            # how long it waited behind the messages before it (both clocks are monotonic)
            queued_ms = (time.monotonic() - received.received_at) * 1e3
            for output in await asyncio.to_thread(handlers[key], message):
                publishers[type(output)].put(output)
            if isinstance(message, PointCloud):
                ctx.health_extra["sweep_ms"] = round((time.perf_counter() - started) * 1e3, 2)
                ctx.health_extra["sweep_queued_ms"] = round(queued_ms, 2)
                ctx.health_extra.update(core.health())
                ctx.worker_cpu_s.update(core.worker_cpu_s())
                ctx.health_extra.update({k: round(v, 2) for k, v in core.stage_ms.items()})
                ctx.health_extra["inbox"] = inbox.qsize()
                ctx.health_extra.update({f"stale_{k.rsplit('/', 2)[-2]}_{k.rsplit('/', 1)[-1]}": n for k, n in inbox.replaced.items()})
    finally:
        core.close()


if __name__ == "__main__":
    run(NAME, main, PerceptionSettings)
