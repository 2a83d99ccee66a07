"""The perception core end to end on simulator messages: what comes out, and how it copes with
camera frames before their sweep, missing camera info and sweeps out of order."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.perception.config import PerceptionOptions, PerceptionSettings
from services.perception.pipeline import Perception
from services.sim.agents import CrowdConfig
from services.sim.core import Simulation, SimulationConfig
from services.sim.robot import RobotState
from shared.messages import EgoState, InitialPose, MoverTracks, ObjectObservations, Pose
from shared.world import load_world
from tests.campus import CAMPUS, write_campus


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """15 s east along the campus walk, shared by the tests (they only read it)."""
    world = load_world(write_campus(tmp_path_factory.mktemp("campus")), seed=0, synthetic_density=10.0, origin=(CAMPUS.lat0, CAMPUS.lon0))
    sim = Simulation(world, SimulationConfig(crowd=CrowdConfig(pedestrians=6, vehicles=1, quasi_static=2)),
                     seed=2, start=RobotState(-45.0, -20.0, 0.0, 0.0, 0.0))
    return world, sim, [sim.step(1.5, 0.0) for _ in range(150)]


def perception_for(world, sim, **options) -> Perception:
    options.setdefault("odometry_runner", "inline")
    return Perception(PerceptionOptions(**options), world.frame, sim.config.lidar.T_base_lidar)


def feed(perception: Perception, out, camera_first: bool = False) -> list:
    m = out.messages
    produced = perception.on_gnss(m["gnss"]) + perception.on_imu(m["imu"]) + perception.on_odometry(m["wheel_odometry"])
    order = ["camera_detections", "lidar"] if camera_first else ["lidar", "camera_detections"]
    for name in order:
        if name == "lidar":
            produced += perception.on_cloud(m["lidar"])
        elif name in m:
            produced += perception.on_detections(m[name])
    return produced


def test_ego_movers_and_objects_come_out_of_a_drive(drive):
    world, sim, outs = drive
    perception = perception_for(world, sim)
    perception.on_camera_info(sim.camera.info())
    produced = [msg for out in outs for msg in feed(perception, out)]
    egos = [m for m in produced if isinstance(m, EgoState)]
    assert len(egos) == len(outs)  # one per tick, though IMU and sweep share the stamp
    last, truth = egos[-1], outs[-1].truth_robot
    assert math.hypot(last.pose.x - truth.pose.x, last.pose.y - truth.pose.y) < 0.3
    assert {"gnss", "imu", "odometry", "lidar_odometry"} <= set(last.sources)
    movers = [m for m in produced if isinstance(m, MoverTracks)]
    assert len(movers) == len(outs) and any(m.tracks for m in movers)
    observations = [o for m in produced if isinstance(m, ObjectObservations) for o in m.observations]
    assert observations
    for o in observations:
        assert o.label in o.labels and o.points >= 3 and o.lat is not None
        assert o.box.size.x > 0 and o.box.size.z > 0
    # positions are in the map frame: near where the robot drove
    assert all(abs(o.position.y + 20.0) < 25.0 for o in observations)


def test_a_camera_frame_before_its_sweep_waits_for_it(drive):
    world, sim, outs = drive
    in_order = perception_for(world, sim)
    camera_first = perception_for(world, sim)
    for p in (in_order, camera_first):
        p.on_camera_info(sim.camera.info())

    def observed(perception, **kw):
        return [(m.stamp, [(o.track_id, round(o.position.x, 6)) for o in m.observations])
                for out in outs for m in feed(perception, out, **kw) if isinstance(m, ObjectObservations)]

    assert observed(camera_first, camera_first=True) == observed(in_order)
    assert camera_first.counts["frames_unpaired"] == 0


def test_without_camera_info_frames_are_counted_not_lost_silently(drive):
    world, sim, outs = drive
    perception = perception_for(world, sim)
    produced = [m for out in outs[:20] for m in feed(perception, out)]
    assert not any(isinstance(m, ObjectObservations) and m.observations for m in produced)
    assert perception.counts["frames_without_camera_info"] > 0


def test_a_sweep_out_of_order_is_skipped_and_counted(drive):
    world, sim, outs = drive
    perception = perception_for(world, sim, lidar_odometry=False)
    for out in outs[:10]:
        feed(perception, out)
    late = outs[5].messages["lidar"]
    assert perception.on_cloud(late) == [] or perception.counts["sweeps_out_of_order"] == 1
    assert perception.counts["sweeps_out_of_order"] == 1
    assert any(isinstance(m, MoverTracks) for m in feed(perception, outs[10]))


def test_settings_take_nested_core_configs_from_yaml_like_dicts():
    settings = PerceptionSettings(perception={"movers": {"gate_m": 3.0}, "odometry": {"voxel_size_m": 1.0},
                                              "detector": {"backend": "simulator"}})
    assert settings.perception.movers.gate_m == 3.0
    assert settings.perception.odometry.voxel_size_m == 1.0
    with pytest.raises(ValueError):
        PerceptionSettings(perception={"detector": {"backend": "magic"}})
    assert np.isfinite(settings.perception.max_sync_s)


def test_odometry_in_a_process_or_a_thread_gives_the_same_result_as_inline(drive):
    world, sim, outs = drive

    def run(runner: str) -> list:
        perception = perception_for(world, sim, odometry_runner=runner)
        perception.on_camera_info(sim.camera.info())
        try:
            produced = [m.model_dump_json() for out in outs[:60] for m in feed(perception, out)]
            assert 25 <= perception.health()["lidar_odometry_used"] <= 30  # every second sweep of 60
            # a child process's CPU is its own: the service's health adds it (none elsewhere)
            workers = perception.worker_cpu_s()
            assert (workers["lidar_odometry"] > 0.05) if runner == "process" else workers == {}
            return produced
        finally:
            perception.close()

    inline = run("inline")
    assert run("thread") == inline
    assert run("process") == inline


def test_the_odometry_process_runs_at_the_niceness_it_is_given():
    """Its increment is fused at the next sweep, so it can let this sweep's tracking go first."""
    import os

    from services.perception.lidar_odometry import LidarOdometryConfig
    from services.perception.pipeline import OdometryRunner

    runner = OdometryRunner("process", LidarOdometryConfig(), np.eye(4), None, niceness=3)
    try:
        (pid,) = runner._pool._processes
        assert os.getpriority(os.PRIO_PROCESS, pid) == os.getpriority(os.PRIO_PROCESS, 0) + 3
    finally:
        runner.close()


def test_every_sweep_can_go_to_the_odometry(drive):
    world, sim, outs = drive
    perception = perception_for(world, sim, odometry_runner="inline", odometry_every=1)
    perception.on_camera_info(sim.camera.info())
    for out in outs[:60]:
        feed(perception, out)
    assert perception.health()["lidar_odometry_used"] > 50


@pytest.mark.parametrize("runner", ["inline", "process"])
def test_an_initial_pose_relocalises_after_the_robot_is_placed_elsewhere(tmp_path, runner):
    """The simulator's harness moves the robot 40 m between two episodes. With the initial pose
    the estimate starts again there, and the odometry matches the new place's sweeps from
    scratch: the error stays small. Without it the estimate would still be at the old place."""
    world = load_world(write_campus(tmp_path), seed=0, synthetic_density=10.0, origin=(CAMPUS.lat0, CAMPUS.lon0))
    sim = Simulation(world, SimulationConfig(crowd=CrowdConfig(pedestrians=0, vehicles=0, quasi_static=0)),
                     seed=2, start=RobotState(-45.0, -20.0, 0.0, 0.0, 0.0))
    perception = perception_for(world, sim, odometry_runner=runner)
    try:
        for _ in range(30):
            feed(perception, sim.step(1.2, 0.0))
        sim.reset_robot(RobotState(-60.0, -20.0, math.pi, 0.0, 0.0))  # 40 m back, turned round
        truth = sim.state
        out = perception.on_initial_pose(InitialPose(stamp=sim.stamp, pose=Pose(x=truth.x, y=truth.y, yaw=truth.yaw)))
        assert isinstance(out[0], EgoState) and out[0].pose.x == pytest.approx(-60.0)
        assert perception.counts["relocalised"] == 1
        egos = [m for _ in range(30) for m in feed(perception, sim.step(1.2, 0.0)) if isinstance(m, EgoState)]
        last, truth = egos[-1], sim.state
        assert math.hypot(last.pose.x - truth.x, last.pose.y - truth.y) < 0.3
        assert abs(math.remainder(last.pose.yaw - truth.yaw, 2 * math.pi)) < 0.05
    finally:
        perception.close()


def test_a_sweep_goes_out_while_its_registration_runs_and_the_increment_is_fused_at_the_next(drive, monkeypatch):
    import threading

    from services.perception import pipeline

    world, sim, outs = drive
    gate, registered = threading.Event(), []
    real = pipeline._register

    def held(odometry, stamp, points, timed):
        gate.wait(timeout=10.0)  # a slow kiss-icp: it finishes only when the test lets it
        registered.append(stamp)
        return real(odometry, stamp, points, timed)

    monkeypatch.setattr(pipeline, "_register", held)
    perception = perception_for(world, sim, odometry_runner="thread", odometry_every=1)
    perception.on_camera_info(sim.camera.info())
    try:
        gate.set()
        for out in outs[:20]:
            feed(perception, out)
        gate.clear()
        produced = feed(perception, outs[20])  # its sweep is with the worker, held
        assert not gate.is_set() and registered[-1] < outs[20].messages["lidar"].stamp
        assert {type(m) for m in produced} >= {EgoState, MoverTracks}  # out without waiting
        # the frame of that sweep waits for the sweep's pose to take its increment (the one
        # before it, waiting for sweep 19's, comes out now)
        frame = outs[20].messages["camera_detections"].stamp
        assert [m.stamp for m in produced if isinstance(m, ObjectObservations)] == [outs[19].messages["camera_detections"].stamp]
        used = perception.ego.counts["lidar_used"]
        gate.set()
        after = feed(perception, outs[21])
        assert perception.ego.counts["lidar_used"] == used + 1  # sweep 20's increment, fused now
        assert [m.stamp for m in after if isinstance(m, ObjectObservations)] == [frame]
    finally:
        gate.set()
        perception.close()


def test_late_fusion_keeps_the_estimate_of_waiting_for_each_registration(drive):
    world, sim, outs = drive
    final, used = {}, {}
    for late in (True, False):
        perception = perception_for(world, sim, odometry_late=late)
        perception.on_camera_info(sim.camera.info())
        egos = [m for out in outs for m in feed(perception, out) if isinstance(m, EgoState)]
        used[late] = perception.ego.counts["lidar_used"], perception.ego.counts["lidar_rejected"]
        truth = outs[-1].truth_robot.pose
        final[late] = (egos[-1].pose.x, egos[-1].pose.y)
        assert math.hypot(final[late][0] - truth.x, final[late][1] - truth.y) < 0.3
    # the same increments taken and gated out, give or take one at the gate's edge: late, the
    # gate judges an increment against an estimate that has taken a few more GNSS fixes
    assert used[True][0] >= 60 and all(abs(a - b) <= 1 for a, b in zip(used[True], used[False], strict=True))
    assert math.dist(final[True], final[False]) < 0.05
