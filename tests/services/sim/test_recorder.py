"""The flight recorder: the seconds before a contact, told tick by tick."""

import math

import pytest

from services.sim.agents import Agent, AgentKind
from services.sim.recorder import FlightRecorder, in_robot_frame
from services.sim.robot import RobotState
from shared.messages import Box3D, MotionState, MoverTrack, MoverTracks, NavState, NavStatus, Vec3


def car(x: float, y: float, vx: float = 0.0) -> Agent:
    return Agent(id=1000040, kind=AgentKind.VEHICLE, label="car", radius=1.0, height=1.5, x=x, y=y, vx=vx)


def track(x: float, y: float, vx: float, state: MotionState = MotionState.DYNAMIC) -> MoverTracks:
    box = Box3D(center=Vec3(x=x, y=y, z=0.75), size=Vec3(x=4.2, y=1.8, z=1.5), yaw=0.0)
    return MoverTracks(stamp=0.0, tracks=[MoverTrack(track_id=13, label="car", box=box, velocity=Vec3(x=vx),
                                                     motion_state=state)])


def test_a_contact_is_told_from_the_seconds_before_it_with_the_mover_as_it_was_and_as_tracked():
    recorder = FlightRecorder(seconds=3.0)
    # the robot walks east at 1 m/s; a car comes head on, brakes and stops 1.4 m ahead of it
    # (3.2 s after the start); the tracker's velocity lags the car's by 1.6 s
    car_x, speeds = 12.0, [max(0.0, 4.0 - 0.125 * k) for k in range(41)]
    for k in range(41):
        t = 0.1 * k
        robot = RobotState(x=t * 1.0, y=0.0, yaw=0.0, v=1.0)
        car_x -= speeds[k] * 0.1
        lagging = speeds[max(k - 16, 0)]
        status = NavStatus(stamp=t, state=NavState.NAVIGATING, reason="waiting for a car standing in the road to go"
                           if k > 30 else "")
        recorder.record(t, robot, (1.0, -0.75 if k == 40 else 0.0, "escaping" if k == 40 else ""),
                        [car(car_x, 0.0, -speeds[k])], track(car_x + 0.2, 0.1, -lagging), status)
    lines = recorder.story(("agent", 1000040), what="vehicle")
    assert len(recorder.frames) == 31  # 3 s of 0.1 s ticks, both ends kept
    assert [line.split(" s:")[0] for line in lines] == ["-3.0", "-2.5", "-2.0", "-1.5", "-1.0", "-0.5", "+0.0"]
    first, last = lines[0], lines[-1]
    assert first.startswith("-3.0 s: robot (1.00, 0.00) v 1.00 heading 0 deg, command v 1.00 w 0.00 (tracking)")
    assert "planner navigating;" in first and "planner navigating (waiting for a car standing" in last
    assert "command v 1.00 w -0.75 (escaping)" in last
    # the car as it was (standing, just ahead) and as it was tracked (still driving, 0.2 m off)
    ahead = car_x - 4.0
    assert f"vehicle {ahead:+.2f} m ahead +0.00 m left, standing" in last
    assert "tracked as 13 (car, dynamic, 1.0 m/s heading 180 deg, 4.2 x 1.8 m, 0.22 m off)" in last
    assert car_x - 4.0 == pytest.approx(1.4)
    assert f"vehicle {12.0 - sum(speeds[:11]) * 0.1 - 1.0:+.2f} m ahead" in first
    assert f"{speeds[10]:.1f} m/s heading 180 deg; tracked as 13 (car, dynamic, {speeds[0]:.1f} m/s" in first


def test_a_contact_with_something_fixed_is_told_with_the_robot_and_what_drove_it():
    recorder = FlightRecorder(seconds=1.0)
    for k in range(5):
        recorder.record(0.1 * k, RobotState(x=0.0, y=0.1 * k, yaw=math.pi / 2, v=0.6), (0.6, 0.0, "tracking"), [])
    lines = recorder.story(("building", "way/1"), every_s=0.2)
    assert lines == [f"{t} s: robot (0.00, {y}) v 0.60 heading 90 deg, command v 0.60 w 0.00 (tracking)"
                     for t, y in (("-0.4", "0.00"), ("-0.2", "0.20"), ("+0.0", "0.40"))]


def test_what_the_recorder_did_not_see_is_said_so():
    recorder = FlightRecorder(seconds=1.0, radius_m=15.0)
    robot = RobotState(x=0.0, y=0.0, yaw=0.0, v=0.0)
    recorder.record(0.0, robot, (0.0, 0.0, "no fresh command"), [car(30.0, 0.0)])  # beyond the radius, no tracks followed
    recorder.record(0.1, robot, (0.0, 0.0, "no fresh command"), [car(3.0, 0.0)])
    recorder.record(0.2, robot, (0.0, 0.0, ""), [car(3.0, 0.0)], track(12.0, 0.0, 0.0))  # a track, but far from the car
    lines = recorder.story(("agent", 1000040), every_s=0.1)
    assert "it not within the recorder's radius" in lines[0] and "(no fresh command)" in lines[0]
    assert lines[1].endswith("it +3.00 m ahead +0.00 m left, standing; perception's tracks not followed")
    assert lines[2].endswith("not tracked")
    assert "planner" not in lines[2]  # the planner not followed
    assert FlightRecorder().story(("agent", 1)) == []  # nothing recorded yet


def test_points_in_the_robot_frame_and_bad_settings():
    robot = RobotState(x=1.0, y=1.0, yaw=math.pi / 2)
    ahead, left = in_robot_frame(robot, 1.0, 3.0)
    assert ahead == pytest.approx(2.0) and left == pytest.approx(0.0)
    ahead, left = in_robot_frame(robot, 0.0, 1.0)
    assert ahead == pytest.approx(0.0) and left == pytest.approx(1.0)
    with pytest.raises(ValueError):
        FlightRecorder(seconds=0.0)
