import math

import pytest

from services.sim.robot import RobotState, Unicycle, UnicycleLimits, wrap_angle


def run(robot: Unicycle, state: RobotState, v: float, w: float, dt: float, n: int) -> RobotState:
    for _ in range(n):
        state = robot.step(state, v, w, dt)
    return state


def test_straight_line_at_constant_speed_is_exact():
    robot = Unicycle()
    start = RobotState(x=1.0, y=2.0, yaw=math.pi / 2, v=1.0)
    end = run(robot, start, 1.0, 0.0, 0.1, 100)  # 10 s north at 1 m/s
    assert end.x == pytest.approx(1.0, abs=1e-9)
    assert end.y == pytest.approx(12.0, abs=1e-9)
    assert end.yaw == pytest.approx(math.pi / 2)
    assert (end.v, end.omega) == (1.0, 0.0)


def test_full_circle_returns_to_start_on_the_right_radius():
    robot = Unicycle()
    v, w = 1.0, 0.5  # radius 2 m, period 4*pi s
    start = RobotState(v=v, omega=w)
    dt = 0.05
    n = round(4 * math.pi / dt)
    quarter = run(robot, start, v, w, 4 * math.pi / 4 / 10, 10)  # quarter turn in 10 coarse steps
    assert quarter.x == pytest.approx(2.0, abs=1e-9)  # exact arcs: (R sin 90°, R(1 - cos 90°))
    assert quarter.y == pytest.approx(2.0, abs=1e-9)
    assert quarter.yaw == pytest.approx(math.pi / 2, abs=1e-9)
    end = run(robot, start, v, w, 4 * math.pi / n, n)
    assert end.x == pytest.approx(0.0, abs=1e-9)
    assert end.y == pytest.approx(0.0, abs=1e-9)
    assert abs(wrap_angle(end.yaw)) < 1e-9


def test_acceleration_limits_are_honoured():
    limits = UnicycleLimits(a_max=1.0, alpha_max=3.0)
    robot = Unicycle(limits)
    s = RobotState()
    speeds, rates = [], []
    for _ in range(20):
        s = robot.step(s, 1.5, 1.5, 0.1)
        speeds.append(s.v)
        rates.append(s.omega)
    assert speeds[:3] == pytest.approx([0.1, 0.2, 0.3])
    assert speeds[14] == pytest.approx(1.5) and speeds[-1] == 1.5
    assert rates[:5] == pytest.approx([0.3, 0.6, 0.9, 1.2, 1.5])
    assert rates[-1] == 1.5
    # braking is limited too: from 1.5 m/s a stop command takes 1.5 s
    s = robot.step(s, 0.0, 0.0, 0.5)
    assert s.v == pytest.approx(1.0) and s.omega == pytest.approx(0.0)


def test_commands_are_clamped_to_the_limits():
    robot = Unicycle(UnicycleLimits(a_max=100.0, alpha_max=100.0))
    s = robot.step(RobotState(), 9.0, -9.0, 0.1)
    assert (s.v, s.omega) == (1.5, -1.5)
    s = robot.step(s, -9.0, 9.0, 0.1)
    assert (s.v, s.omega) == (-0.5, 1.5)
    assert robot.clamp_command(float("nan"), float("inf")) == (0.0, 0.0)
    # a state set outside the limits is brought inside at once
    s = robot.step(RobotState(v=5.0), 5.0, 0.0, 0.1)
    assert s.v == 1.5


def test_yaw_wraps_to_minus_pi_exclusive_pi_inclusive():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-5 * math.pi / 2) == pytest.approx(-math.pi / 2)
    robot = Unicycle()
    s = RobotState(yaw=math.pi - 0.05, omega=1.0)
    s = robot.step(s, 0.0, 1.0, 0.1)  # turning in place past +pi
    assert s.yaw == pytest.approx(-math.pi + 0.05)
    assert (s.x, s.y) == (0.0, 0.0)


def test_bad_dt_and_limits_are_refused():
    with pytest.raises(ValueError):
        Unicycle().step(RobotState(), 1.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        UnicycleLimits(v_min=0.2)
    with pytest.raises(ValueError):
        UnicycleLimits(v_max=float("inf"))
