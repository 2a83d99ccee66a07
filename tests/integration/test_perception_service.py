"""Perception as its own process beside the simulator: ego state, movers and objects on the
bus from real sensor messages, garbage dropped and counted, an unusable detector refused."""

from __future__ import annotations

import asyncio
import math
import sys

from services.sim.tasks import dump_tasks, parse_tasks
from shared.messages import (
    ControlCommand,
    EgoState,
    Health,
    MoverTracks,
    ObjectObservations,
)
from tests.campus import CAMPUS, campus_file  # noqa: F401  (fixture)
from tests.conftest import free_port, malformed_counted, spawn, stop
from tests.integration.test_sim_service import sim_env


async def test_perception_publishes_ego_movers_and_objects_from_the_simulator(campus_file, tmp_path, hub_env, make_bus):  # noqa: F811
    # start 15 m short of the bench at (-5, -23), facing east along the walk, the cone beyond
    (slat, slon, _), (tlat, tlon, _) = CAMPUS.to_wgs84(-20.0, -20.0, 0.0), CAMPUS.to_wgs84(40.0, -20.0, 0.0)
    tasks = dump_tasks(parse_tasks([{"id": "east", "instruction": "walk east", "range": "small",
                                     "start": {"lat": float(slat), "lon": float(slon), "yaw": 0.0},
                                     "target": {"lat": float(tlat), "lon": float(tlon)}}]), tmp_path / "tasks.json")
    robot = f"perc{free_port()}"
    bus = await make_bus()
    ego = bus.subscribe(f"causalnav/{robot}/perception/ego", EgoState, queue_size=256)
    movers = bus.subscribe(f"causalnav/{robot}/perception/movers", MoverTracks, queue_size=256)
    objects = bus.subscribe(f"causalnav/{robot}/perception/objects", ObjectObservations, queue_size=256)
    truth = bus.subscribe("causalnav/sim/truth/robot", EgoState, queue_size=256)
    health = bus.subscribe(f"causalnav/{robot}/perception/health", Health, queue_size=16)
    cmd = bus.publisher(f"causalnav/{robot}/control/cmd", ControlCommand)
    garbage = bus.publisher(f"causalnav/{robot}/sensors/lidar/points", ControlCommand)
    env = sim_env(hub_env, robot, CAUSALNAV_SIM__PEDESTRIANS="4", CAUSALNAV_SIM__SEED="1", CAUSALNAV_SIM__SYNTHETIC_DENSITY="10",
                  CAUSALNAV_SIM__INFO_PERIOD_S="0.2")
    sim = spawn([sys.executable, "-m", "services.sim", "--map", str(campus_file), "--tasks", str(tasks)], env=env)
    perception = spawn([sys.executable, "-m", "services.perception"],
                       env={**hub_env, "CAUSALNAV_ROBOT": robot, "CAUSALNAV_HEALTH_PERIOD_S": "0.5"})
    try:
        first = (await ego.recv(timeout=90)).message
        assert first.frame == "map" and first.lat is not None and "gnss" in first.sources
        # drive east along the walk; perception must follow
        seen: list = []

        async def collect() -> None:
            async for received in objects:
                seen.extend(received.message.observations)

        collector = asyncio.ensure_future(collect())
        errors = []
        # up to 25 s of sensor time at 10 Hz: past the bench (15 m), the cone (30 m) and the
        # synthetic objects along the walk; done once objects came and 8 s have passed
        for tick in range(250):
            if tick >= 80 and seen:
                break
            state = (await ego.recv(timeout=10)).message
            cmd.put(ControlCommand(stamp=state.stamp, linear=1.2, angular=0.0))
            if (t := truth.latest()) is not None:
                # both frames share the map origin the simulator published; compare in WGS84
                e, n, _ = CAMPUS.to_enu(state.lat, state.lon, 0.0)
                te, tn, _ = CAMPUS.to_enu(t.message.lat, t.message.lon, 0.0)
                errors.append(math.hypot(e - te, n - tn))
        assert errors and max(errors[5:]) < 1.0, errors
        tracks = (await movers.recv(timeout=5)).message
        assert tracks.frame == "map" and isinstance(tracks.tracks, list)
        collector.cancel()
        report = health.latest().message
        assert seen, f"no object observations in 25 s of driving past objects: {report.extra}"
        assert all(o.label in o.labels and o.lat is not None for o in seen)
        garbage.put(ControlCommand(stamp=0.0))  # wrong type on the LiDAR key
        await malformed_counted(health, "sweep")
        assert perception.poll() is None, "perception died on a malformed message"
    finally:
        cmd.put(ControlCommand(stamp=1e9))
        codes = stop(perception), stop(sim)
    output = perception.stdout.read()
    assert codes == (0, 0), output


async def test_yolo_world_without_weights_stops_with_a_clear_configuration_error(hub_env):
    perception = spawn([sys.executable, "-m", "services.perception"],
                       env={**hub_env, "CAUSALNAV_PERCEPTION__DETECTOR__BACKEND": "yolo_world"})
    try:
        code = await asyncio.to_thread(perception.wait, 60)
    finally:
        stop(perception)
    output = perception.stdout.read()
    assert code == 2, output
    assert "weights" in output
