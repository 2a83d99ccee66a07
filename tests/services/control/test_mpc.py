"""The NMPC-CBF solve on its own: its plan obeys the model and the limits, its first step is
checked against every barrier, and when it cannot be trusted the robot brakes."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from services.control.mpc import NMPC, MPCConfig, barrier, unicycle_step

N, DT = 20, 0.1
PED_SAFE = 0.35 + 0.3 + 0.15  # the robot's radius, a pedestrian's, the margin


def straight(t: float, speed: float = 1.2, y: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    k = np.arange(N + 1)
    ref = np.c_[speed * (t + k * DT), np.full(N + 1, y), np.zeros(N + 1)]
    return ref, np.c_[np.full(N, speed), np.zeros(N)]


@pytest.fixture(scope="module", params=["fatrop", "ipopt"])
def mpc(request):
    # interpreted: the same numbers on every run; ipopt's CPU limit (50 ms, a bound for the
    # service) lifted, so that a slow machine does not fail a test of what the plan obeys
    return NMPC(MPCConfig(solver=request.param, compile="off", max_cpu_s=2.0))


def test_the_plan_obeys_the_model_and_the_limits(mpc):
    mpc.reset()
    ref, inputs = straight(0.0, y=1.0)  # a reference 1 m to the left of a robot at rest
    sol = mpc.solve((0.0, 0.0, 0.0), (0.0, 0.0), ref, inputs, np.zeros((0, 5)))
    assert sol.ok, sol.status
    c = mpc.config
    for k in range(N):  # the predicted states are the RK4 steps of the commands
        assert np.allclose(sol.states[k + 1], unicycle_step(sol.states[k], sol.inputs[k], DT), atol=1e-6)
    assert (sol.inputs[:, 0] >= c.v_min - 1e-6).all() and (sol.inputs[:, 0] <= c.v_max + 1e-6).all()
    assert (np.abs(sol.inputs[:, 1]) <= c.omega_max + 1e-6).all()
    steps = np.diff(np.vstack([[0.0, 0.0], sol.inputs]), axis=0)
    assert (np.abs(steps[:, 0]) <= c.a_max * DT + 1e-6).all() and (np.abs(steps[:, 1]) <= c.alpha_max * DT + 1e-6).all()
    v, omega = sol.command
    assert 0 < v <= c.a_max * DT + 1e-6 and omega > 0  # off it goes, turning toward the reference
    assert np.hypot(*(sol.states[-1, :2] - ref[-1, :2])) < 1.0  # and it reaches it within the horizon


def test_a_head_on_pedestrian_is_avoided_and_every_step_keeps_the_barrier(mpc):
    mpc.reset()
    lam = mpc.config.cbf_lambda
    state, last = np.zeros(3), (1.0, 0.0)
    gaps = []
    for n in range(70):
        t = n * DT
        ped = np.array([[7.0 - 1.0 * t, 0.05, -1.0, 0.0, PED_SAFE]])
        sol = mpc.solve(state, last, *straight(t), ped)
        nxt = unicycle_step(state, np.array(sol.command), DT)
        # the executed step, against the pedestrian where it then really is
        assert barrier(nxt, ped[0], DT) >= (1 - lam) * barrier(state, ped[0], 0.0) - 1e-3, (n, sol.status)
        gaps.append(math.hypot(nxt[0] - (ped[0, 0] - DT), nxt[1] - ped[0, 1]))
        state, last = nxt, sol.command
    assert min(gaps) >= PED_SAFE - 1e-3
    assert state[0] > 6.0 and abs(state[1]) < 0.5  # past it, and back on the line


def test_a_robot_already_inside_the_safety_disc_backs_off_or_brakes(mpc):
    """A pedestrian 0.5 m ahead walks into the robot: the command keeps the barrier, or brakes,
    or breaks it (nearly) no more than braking would; whatever the solver says, the reason is given."""
    mpc.reset()
    ped = np.array([[0.5, 0.0, -1.5, 0.0, PED_SAFE]])
    sol = mpc.solve((0.0, 0.0, 0.0), (1.0, 0.0), *straight(0.0), ped)
    nxt = unicycle_step(np.zeros(3), np.array(sol.command), DT)
    lam = mpc.config.cbf_lambda
    kept = barrier(nxt, ped[0], DT) >= (1 - lam) * barrier(np.zeros(3), ped[0], 0.0) - 1e-3
    braked = sol.command == pytest.approx(mpc.brake((1.0, 0.0)))
    least = mpc.first_step_margin(np.zeros(3), sol.command, ped) >= mpc.first_step_margin(np.zeros(3), mpc.brake((1.0, 0.0)), ped) - 1e-2
    assert kept or braked or least, sol
    assert sol.status
    if not sol.ok:
        assert any(word in sol.status for word in ("braking", "evading", "escaping", "previous plan", "solver's plan"))


def test_brake_decelerates_within_the_limits():
    c = MPCConfig(compile="off")
    mpc = NMPC.__new__(NMPC)
    mpc.config = c
    assert mpc.brake((1.0, 0.5)) == pytest.approx((1.0 - c.a_max * DT, 0.5 - c.alpha_max * DT if 0.5 > c.alpha_max * DT else 0.0))
    assert mpc.brake((0.05, -0.1)) == (0.0, -0.0)
    assert mpc.brake((-0.3, 0.0))[0] == pytest.approx(-0.2)


def test_too_many_obstacles_is_an_error_not_a_silent_cut(mpc):
    with pytest.raises(ValueError, match="slots"):
        mpc.solve((0, 0, 0), (0, 0), *straight(0.0), np.ones((mpc.config.max_obstacles + 1, 5)))


def test_without_the_solver_the_fallback_gets_out_of_the_way():
    """The solver never converges (one iteration allowed): every command is the fallback's.
    Someone walks straight at a robot that is told to stay where it is; braking (staying) would
    be walked into, so the fallback's whole-horizon rollouts move it off their line, and every
    executed step keeps the barrier."""
    mpc = NMPC(MPCConfig(max_iter=1, retry_every=10**6, compile="off"))
    lam = mpc.config.cbf_lambda
    hold = np.zeros((N + 1, 3)), np.zeros((N, 2))
    state, last = np.zeros(3), np.zeros(2)
    gaps, statuses = [], set()
    for n in range(40):
        ped = np.array([[0.0, 3.0 - 1.2 * n * DT, 0.0, -1.2, PED_SAFE]])
        sol = mpc.solve(state, last, *hold, ped)
        assert not sol.ok
        statuses.add(sol.status.split(":")[0])
        nxt = unicycle_step(state, np.array(sol.command), DT)
        assert barrier(nxt, ped[0], DT) >= (1 - lam) * barrier(state, ped[0], 0.0) - 1e-3, (n, sol.status)
        gaps.append(math.hypot(nxt[0] - ped[0, 0], nxt[1] - (ped[0, 1] - 1.2 * DT)))
        state, last = nxt, np.array(sol.command)
    assert min(gaps) >= PED_SAFE - 1e-3
    assert abs(state[0]) > 0.5  # it left the pedestrian's line
    assert "evading" in statuses


def test_a_failing_compiler_leaves_the_solver_interpreted(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("CC", "false")
    mpc = NMPC(MPCConfig(compile="wait", cache_dir=str(tmp_path)))
    assert not mpc.compiled
    assert "stays interpreted" in caplog.text
    assert mpc.solve((0.0, 0.0, 0.0), (0.0, 0.0), *straight(0.0), np.zeros((0, 5))).ok


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_the_compiled_solver_solves_as_the_interpreted_one(mpc):
    """Compiled once into the cache (about 20 s the first time on a machine), then loaded."""
    if mpc.config.solver != "fatrop":
        pytest.skip("the default solver is the one compiled")
    compiled = NMPC(MPCConfig(compile="wait"))
    assert compiled.compiled
    ped = np.array([[3.0, 0.3, -1.0, 0.0, PED_SAFE]])
    for m in (mpc, compiled):
        m.reset()
    a = mpc.solve((0.0, 0.0, 0.0), (1.0, 0.0), *straight(0.0), ped)
    b = compiled.solve((0.0, 0.0, 0.0), (1.0, 0.0), *straight(0.0), ped)
    assert a.ok and b.ok
    assert np.allclose(a.states, b.states, atol=1e-5)
