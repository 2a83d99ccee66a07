"""NMPC with discrete-time control barrier functions (paper eq. 11), built once with CasADi.

The robot is a unicycle, x = [x, y, θ], u = [v, ω], integrated with RK4 over `dt`. Over a
horizon of N steps the solver minimises

    Σ_k ‖p_k − p_g^k‖²·q_xy + 2(1 − cos(θ_k − θ_g^k))·q_heading + ‖u_k − u_g^k‖²_R + ‖Δu_k‖²_R_rate
    + the same tracking terms at k = N, weighted `q_terminal` times, + slack_weight·Σ s_j

subject to the dynamics (multiple shooting: the states are variables), x_0 = the measured
state, input bounds, acceleration bounds (from the last command on), and for each obstacle j,
along its constant-velocity prediction p_j(k) = p_j + v_j·k·dt,

    h_j(x_{k+1}) − h_j(x_k) + λ·h_j(x_k) ≥ 0,     h_j(x) = ‖(x, y) − p_j(k)‖² − d_j²

— the barrier keeps h ≥ 0 (outside the safety disc) forward invariant, decaying toward the
boundary no faster than (1 − λ) a step. u_g is the reference's own speed and turn rate (with
u_g = 0 the input cost is the paper's ‖u‖²_R, which pulls the robot back from its reference).

**The first step is hard, the rest soft.** The barrier on the step that is executed (k = 0)
is a hard constraint; on later steps each obstacle has one slack s_j ≥ 0 under an exact L1
penalty, so a prediction that cannot be honoured two seconds out does not make the whole
problem infeasible now. When the solver fails, or its first step would break a barrier after
all, the command is the previous plan's next step if it still passes the check, else the
safest one-step command within the acceleration limits (`_fallback`), braking when braking
keeps every barrier. When no command does (someone walks into the robot faster than it can
get away in one step), the problem is solved once more with the executed step's barrier
slackened too, and its first step is taken if it breaks the barriers less than braking: the
robot gets out of the way rather than wait to be walked into.

Built once (`nlpsol` with `expand=True`: an SX graph, no virtual machine overhead) in a
stage-wise form (see `_build`) for fatrop, the default, whose Riccati recursion makes an
iteration cheap; ipopt takes the same problem. Solved warm: the previous solution shifted by
one step, its multipliers too. Obstacles fill a fixed number of slots (`max_obstacles`); empty
slots are switched off by their `active` flag, so the problem's structure never changes.

**Someone walking straight at the robot** is a saddle for a local solver: from a plan on the
line, left and right look alike and it brakes behind the barrier instead of going round. So
the reference, where it runs into an oncoming obstacle's predicted path, passes it on the
right; guessed states inside an obstacle's disc are moved to its right too; and a solve
that fails or relaxes a later barrier is tried once more, by ipopt, from the reference with
that push reaching farther (at most every `retry_every` solves, and only within the solve's
time budget); the cheaper of the two plans wins, and an unfinished retry's iterate is where
the next solve starts.

Pure: numbers in, numbers out. CasADi is imported here only.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

OBSTACLE_FIELDS = 6  # x, y, vx, vy, d_safe, active


@dataclass
class MPCConfig:
    horizon: int = 20
    dt: float = 0.1
    v_min: float = -0.3  # a little reverse: backing off is sometimes the only safe move
    v_max: float = 1.5
    omega_max: float = 1.5
    a_max: float = 1.0  # m/s² between steps, and from the last command to the first step
    alpha_max: float = 3.0  # rad/s²
    q_xy: float = 10.0
    q_heading: float = 2.0
    q_terminal: float = 3.0
    r_v: float = 1.0
    r_omega: float = 0.2
    r_dv: float = 1.0
    r_domega: float = 0.2
    cbf_lambda: float = 0.2  # λ: the share of the margin the barrier may lose per step
    max_obstacles: int = 12
    slack_weight: float = 1e4
    tolerance: float = 1e-4
    max_iter: int = 30  # a bound on the worst case: then the previous plan's next step, or a brake
    max_cpu_s: float = 0.05  # ipopt gives up here: a late answer is worth less than a brake
    retry_every: int = 10  # solves between two retries from a fresh guess (each costs an ipopt solve)
    retry_cpu_s: float = 0.01  # the retry's own time limit; it runs only if the solve left this much
    solve_budget_s: float = 0.02  # of this (unfinished, the retry still leaves the next solve its iterate)
    solver: str = "fatrop"  # structure-exploiting (a Riccati recursion per iteration); or "ipopt"
    solver_options: dict = field(default_factory=dict)  # passed on to the solver


@dataclass
class Solution:
    command: tuple[float, float]  # (v, ω) to send now
    ok: bool  # the solver converged and its first step passed the check
    status: str  # ipopt's return status, or why the controller brakes
    solve_ms: float
    iterations: int = 0
    states: np.ndarray | None = None  # (N + 1, 3) the predicted states
    inputs: np.ndarray | None = None  # (N, 2)
    max_slack: float = 0.0  # how far a later barrier had to be relaxed (0: none)
    min_barrier: float = math.inf  # min over active obstacles of h(x_1) − (1 − λ)·h(x_0)


def unicycle_step(state: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """RK4 of ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω (numpy; the same scheme as the solver's)."""
    def f(s):
        return np.array([u[0] * math.cos(s[2]), u[0] * math.sin(s[2]), u[1]])
    k1 = f(state)
    k2 = f(state + dt / 2 * k1)
    k3 = f(state + dt / 2 * k2)
    k4 = f(state + dt * k3)
    return state + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def barrier(state: np.ndarray, obstacle: np.ndarray, t: float) -> float:
    """h of one obstacle row (x, y, vx, vy, d) at time t along its prediction."""
    px, py = obstacle[0] + obstacle[2] * t, obstacle[1] + obstacle[3] * t
    return (state[0] - px) ** 2 + (state[1] - py) ** 2 - obstacle[4] ** 2


class NMPC:
    def __init__(self, config: MPCConfig | None = None) -> None:
        self.config = config or MPCConfig()
        self._build()
        self._warm: dict[str, np.ndarray] | None = None
        self._since_retry = self.config.retry_every
        self._hint: tuple[np.ndarray, np.ndarray] | None = None  # an unfinished retry's plan, to start from
        self.last_status = ""
        # the previous solve's trajectory, for the shifted warm start
        self._prev_x: np.ndarray | None = None
        self._prev_u: np.ndarray | None = None

    # --- the problem, built once ----------------------------------------------------------
    def _build(self) -> None:
        """Stage-wise: stage k holds the state s_k = [x, y, θ, v, ω] (the pose and the command of
        the step before) and the input c_k = [a, α, slack]; the command over step k is
        (v, ω) + (a, α)·dt, so speed limits are state bounds and acceleration limits input
        bounds, and every constraint couples a stage only to the next one through the dynamics
        (the barrier on x_{k+1} is written through the step from x_k). That is the structure a
        Riccati-based solver (fatrop) exploits; ipopt gains fewer general constraints."""
        import casadi as ca

        c = self.config
        N, M, dt = c.horizon, c.max_obstacles, c.dt
        x0 = ca.SX.sym("x0", 3)
        u_last = ca.SX.sym("u_last", 2)
        rescue = ca.SX.sym("rescue")  # 1: the executed step's barrier is slackened too
        ref = ca.SX.sym("ref", 3, N + 1)
        u_ref = ca.SX.sym("u_ref", 2, N)
        obs = ca.SX.sym("obs", OBSTACLE_FIELDS, M)

        pose, u = ca.SX.sym("pose", 3), ca.SX.sym("u", 2)
        rhs = ca.vertcat(u[0] * ca.cos(pose[2]), u[0] * ca.sin(pose[2]), u[1])
        f = ca.Function("f", [pose, u], [rhs])
        k1 = f(pose, u)
        k2 = f(pose + dt / 2 * k1, u)
        k3 = f(pose + dt / 2 * k2, u)
        k4 = f(pose + dt * k3, u)
        step = ca.Function("step", [pose, u], [pose + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])

        S = [ca.SX.sym(f"s{k}", 5) for k in range(N + 1)]
        C = [ca.SX.sym(f"c{k}", 3) for k in range(N)]

        def tracking(k: int) -> ca.SX:
            e = S[k][:2] - ref[:2, k]
            return c.q_xy * ca.sumsqr(e) + c.q_heading * 2 * (1 - ca.cos(S[k][2] - ref[2, k]))

        def h(xy: ca.SX, k: int, j: int) -> ca.SX:
            px = obs[0, j] + obs[2, j] * (k * dt)
            py = obs[1, j] + obs[3, j] * (k * dt)
            return (xy[0] - px) ** 2 + (xy[1] - py) ** 2 - obs[4, j] ** 2

        cost = 0
        w, lbw, ubw = [], [], []
        g, lbg, ubg, equality = [], [], [], []

        def constrain(expr, lo, hi, eq: bool) -> None:
            g.append(expr)
            n = expr.shape[0]
            lbg.extend([lo] * n)
            ubg.extend([hi] * n)
            equality.extend([eq] * n)

        for k in range(N + 1):
            w.append(S[k])
            if k == 0:
                lbw += [-math.inf] * 5
                ubw += [math.inf] * 5
            else:
                lbw += [-math.inf] * 3 + [c.v_min, -c.omega_max]
                ubw += [math.inf] * 3 + [c.v_max, c.omega_max]
            if k == N:
                break
            w.append(C[k])
            lbw += [-c.a_max, -c.alpha_max, 0.0]
            ubw += [c.a_max, c.alpha_max, math.inf]
            command = S[k][3:5] + C[k][:2] * dt
            nxt = step(S[k][:3], command)
            if k == 0:
                constrain(S[0] - ca.vertcat(x0, u_last), 0.0, 0.0, True)
            constrain(S[k + 1] - ca.vertcat(nxt, command), 0.0, 0.0, True)
            # the barrier of each obstacle on this step; relaxed by the stage's slack after k = 0
            relax = C[k][2] if k > 0 else rescue * C[k][2]
            # an empty slot reads 1 >= 0: never active (a constant 0 >= 0 would sit on its bound with
            # a zero gradient, a degenerate constraint interior-point solvers stumble over)
            decay = ca.vertcat(*[obs[5, j] * (h(nxt, k + 1, j) - (1 - c.cbf_lambda) * h(S[k], k, j))
                                 + (1 - obs[5, j]) + relax for j in range(M)])
            constrain(decay, 0.0, math.inf, False)
            cost += tracking(k)
            cost += c.r_v * (command[0] - u_ref[0, k]) ** 2 + c.r_omega * (command[1] - u_ref[1, k]) ** 2
            cost += c.r_dv * (C[k][0] * dt) ** 2 + c.r_domega * (C[k][1] * dt) ** 2
            cost += c.slack_weight * C[k][2]
        cost += c.q_terminal * tracking(N)

        nlp = {"x": ca.vertcat(*w), "p": ca.vertcat(x0, u_last, rescue, ca.vec(ref), ca.vec(u_ref), ca.vec(obs)),
               "f": cost, "g": ca.vertcat(*g)}
        fatrop = {"expand": True, "print_time": False, "structure_detection": "auto", "equality": equality,
                  "fatrop": {"print_level": 0, "tol": c.tolerance, "max_iter": c.max_iter, "mu_init": 1e-2,
                             **(c.solver_options if c.solver == "fatrop" else {})}}
        ipopt = {"expand": True, "print_time": False,
                 "ipopt": {"print_level": 0, "sb": "yes", "tol": c.tolerance, "acceptable_tol": 10 * c.tolerance,
                           "max_iter": 3 * c.max_iter, "max_cpu_time": c.max_cpu_s, "warm_start_init_point": "yes",
                           "mu_strategy": "adaptive", **(c.solver_options if c.solver == "ipopt" else {})}}
        if c.solver not in ("fatrop", "ipopt"):
            raise ValueError(f"solver must be fatrop or ipopt, not {c.solver!r}")
        self._solver = ca.nlpsol("nmpc_cbf", c.solver, nlp, fatrop if c.solver == "fatrop" else ipopt)
        # the retry from a fresh guess (see solve) goes to ipopt: slower, but surer from afar
        retry = {**ipopt, "ipopt": {**ipopt["ipopt"], "max_cpu_time": c.retry_cpu_s}}
        self._retry_solver = ca.nlpsol("nmpc_cbf_retry", "ipopt", nlp, retry)
        self._lbw, self._ubw = np.array(lbw), np.array(ubw)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)

    # --- a solve --------------------------------------------------------------------------
    def solve(self, state, last_command, reference: np.ndarray, reference_inputs: np.ndarray,
              obstacles: np.ndarray) -> Solution:
        """state (x, y, θ), last_command (v, ω), reference (N + 1, 3) x, y, θ at k·dt from now,
        reference_inputs (N, 2), obstacles (≤ max_obstacles, 5) x, y, vx, vy, d_safe."""
        c = self.config
        N, M = c.horizon, c.max_obstacles
        state = np.asarray(state, float).reshape(3)
        last = np.asarray(last_command, float).reshape(2)
        reference = np.asarray(reference, float).reshape(N + 1, 3).copy()
        # the heading reference unwrapped next to the robot's own heading: 2π apart is no error
        reference[:, 2] = state[2] + np.angle(np.exp(1j * (np.unwrap(reference[:, 2]) - state[2])))
        reference[:, 2] = np.unwrap(reference[:, 2])
        obstacles = np.asarray(obstacles, float).reshape(-1, 5)
        if len(obstacles) > M:
            raise ValueError(f"{len(obstacles)} obstacles for {M} slots: choose the nearest first")
        oncoming = [o for o in obstacles if self._oncoming(o, reference)]
        self._pass_on_the_right(reference, reference, np.array(oncoming).reshape(-1, 5), 1.5)
        slots = np.zeros((M, OBSTACLE_FIELDS))
        slots[:, 0] = state[0] + 1e3  # empty slots: far away and switched off
        slots[:, 4] = 1.0
        slots[:len(obstacles), :5] = obstacles
        slots[:len(obstacles), 5] = 1.0
        # casadi's vec() stacks columns: a (steps, 3) array's rows, in order
        p = np.concatenate([state, last, [0.0], reference.ravel(), np.asarray(reference_inputs, float).ravel(),
                            slots.ravel()])
        x_guess = self._guess(state, last, reference, reference_inputs, obstacles)
        args = {"x0": x_guess, "p": p, "lbx": self._lbw, "ubx": self._ubw, "lbg": self._lbg, "ubg": self._ubg}
        if self._warm is not None:
            args["lam_x0"], args["lam_g0"] = self._warm["lam_x"], self._warm["lam_g"]
        started = time.perf_counter()
        out, stats = self._run(args, self._solver)
        self._since_retry += 1
        stuck = not stats["converged"] or self._unpack(out["x"])[2].max() > 1e-3
        left = c.solve_budget_s - (time.perf_counter() - started)
        if len(obstacles) and stuck and self._since_retry >= c.retry_every and left >= c.retry_cpu_s:
            self._since_retry = 0
            # the warm plan is stuck behind someone (it relaxes a later barrier, or fails): once
            # more from the reference, every guessed state near an obstacle's path off to its right
            args["x0"] = self._guess(state, last, reference, reference_inputs, obstacles, wide=True)
            args.pop("lam_x0", None)
            args.pop("lam_g0", None)
            retry, retry_stats = self._run(args, self._retry_solver)
            if retry_stats["converged"] and (not stats["converged"] or retry["f"] < out["f"]):
                out, stats = retry, retry_stats
            elif not retry_stats["converged"]:
                # out of time, but on the other side by now: the next solve starts from there
                self._hint = self._unpack(retry["x"])[:2]
        solve_ms = (time.perf_counter() - started) * 1e3
        status, converged, iterations = stats["status"], stats["converged"], stats["iterations"]
        X, U, slack = self._unpack(out["x"])
        limits = ([c.v_min, -c.omega_max], [c.v_max, c.omega_max])
        if converged:
            command = np.clip(U[0], *limits)
            margin = self.first_step_margin(state, command, obstacles)
            if margin >= -1e-3:
                self._warm = {"lam_x": np.asarray(out["lam_x"]).ravel(), "lam_g": np.asarray(out["lam_g"]).ravel()}
                self._prev_x, self._prev_u = X, U
                max_slack = float(slack.max()) if len(obstacles) else 0.0
                return Solution((float(command[0]), float(command[1])), True, status, solve_ms, iterations, X, U,
                                max_slack, margin)
            why = f"its first step would break a barrier by {-margin:.3g}"
        else:
            why = f"the solver stopped ({status})"
        return self._fallback(state, last, obstacles, why, solve_ms, iterations, args)

    def _fallback(self, state: np.ndarray, last: np.ndarray, obstacles: np.ndarray, why: str, solve_ms: float,
                  iterations: int, args: dict | None = None) -> Solution:
        """No trusted solution: the safest command one step can reach. The candidates are the
        previous plan's next step, the brake, and a 5 x 5 grid of the commands the
        acceleration limits allow from the last one; the one whose first step keeps the most
        barrier margin wins (a tie goes to the slower). The previous plan's step is kept if it
        still passes the check."""
        c = self.config
        lo, hi = np.array([c.v_min, -c.omega_max]), np.array([c.v_max, c.omega_max])
        reach = np.array([c.a_max * c.dt, c.alpha_max * c.dt])
        if self._prev_u is not None and len(self._prev_u) > 1:
            step = np.clip(self._prev_u[1], np.maximum(lo, last - reach), np.minimum(hi, last + reach))
            margin = self.first_step_margin(state, step, obstacles)
            if margin >= -1e-3:
                self._prev_x = np.vstack([self._prev_x[1:], self._prev_x[-1:]])
                self._prev_u = np.vstack([self._prev_u[1:], self._prev_u[-1:]])
                self._warm = None
                return Solution((float(step[0]), float(step[1])), False, f"the previous plan's next step: {why}",
                                solve_ms, iterations, min_barrier=margin)
        self._forget()
        brake = np.array(self.brake(last))
        if not len(obstacles):
            return Solution((float(brake[0]), float(brake[1])), False, f"braking: {why}", solve_ms, iterations)
        grid = np.stack(np.meshgrid(np.linspace(-1, 1, 5), np.linspace(-1, 1, 5)), axis=-1).reshape(-1, 2)
        candidates = np.vstack([brake, np.clip(last + grid * reach, lo, hi)])
        margins = np.array([self.first_step_margin(state, u, obstacles) for u in candidates])
        best = int(np.argmax(margins))
        if margins[0] >= -1e-3:
            return Solution((float(brake[0]), float(brake[1])), False, f"braking: {why}", solve_ms, iterations,
                            min_barrier=float(margins[0]))
        if margins[best] < -1e-3 and args is not None:
            # no one-step command keeps every barrier (someone is walking into the robot): the plan
            # that breaks them least, over the whole horizon, first step included, if it beats braking
            rescue_args = {**args, "p": args["p"].copy()}
            rescue_args["p"][5] = 1.0
            out, stats = self._run(rescue_args, self._solver)
            solve_ms += stats["ms"]
            if stats["converged"]:
                _, U, _ = self._unpack(out["x"])
                step = np.clip(U[0], np.maximum(lo, last - reach), np.minimum(hi, last + reach))
                margin = self.first_step_margin(state, step, obstacles)
                if margin > margins[0]:
                    return Solution((float(step[0]), float(step[1])), False,
                                    f"escaping (no command keeps every barrier): {why}", solve_ms,
                                    iterations + stats["iterations"], min_barrier=margin)
        if margins[best] < -1e-3:
            return Solution((float(brake[0]), float(brake[1])), False, f"braking: {why}", solve_ms, iterations,
                            min_barrier=float(margins[0]))
        command = candidates[best]
        return Solution((float(command[0]), float(command[1])), False, f"evading: {why}", solve_ms, iterations,
                        min_barrier=float(margins[best]))

    @staticmethod
    def _run(args: dict, solver) -> tuple[dict, dict]:
        started = time.perf_counter()
        out = solver(**args)
        ms = (time.perf_counter() - started) * 1e3
        stats = solver.stats()
        result = {"x": np.asarray(out["x"]).ravel(), "f": float(out["f"]), "lam_x": out["lam_x"], "lam_g": out["lam_g"]}
        return result, {"status": str(stats.get("unified_return_status", stats.get("return_status", ""))),
                        "converged": bool(stats.get("success")) or "Acceptable" in str(stats.get("return_status", "")),
                        "iterations": int(stats.get("iter_count", 0)), "ms": ms}

    def first_step_margin(self, state: np.ndarray, command, obstacles: np.ndarray) -> float:
        """min over obstacles of h(x_1) − (1 − λ)·h(x_0) for the step `command` makes."""
        if not len(obstacles):
            return math.inf
        nxt = unicycle_step(state, np.asarray(command, float), self.config.dt)
        lam = self.config.cbf_lambda
        return min(barrier(nxt, o, self.config.dt) - (1 - lam) * barrier(state, o, 0.0) for o in obstacles)

    def brake(self, last_command) -> tuple[float, float]:
        """Toward standstill as hard as the limits allow."""
        c = self.config
        v, omega = float(last_command[0]), float(last_command[1])
        dv, dw = c.a_max * c.dt, c.alpha_max * c.dt
        return (math.copysign(max(abs(v) - dv, 0.0), v), math.copysign(max(abs(omega) - dw, 0.0), omega))

    @property
    def plan(self) -> np.ndarray | None:
        """(N + 1, 3) the poses the last trusted solve predicted, or None."""
        return self._prev_x

    def reset(self) -> None:
        """Forget the warm start (a new reference, a jump in the state)."""
        self._forget()

    def _forget(self) -> None:
        self._warm, self._prev_x, self._prev_u, self._hint = None, None, None, None

    def _unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The solver's vector as (N + 1, 3) poses, (N, 2) commands and (N,) slacks."""
        N = self.config.horizon
        stages = w[:8 * N].reshape(N, 8)
        last = w[8 * N:]
        X = np.vstack([stages[:, :3], last[:3]])
        U = np.vstack([stages[1:, 3:5], last[3:5]])  # the command over step k is stored in s_{k+1}
        return X, U, stages[:, 7]

    def _pack(self, X: np.ndarray, U: np.ndarray, last: np.ndarray) -> np.ndarray:
        dt = self.config.dt
        before = np.vstack([last, U])  # the command each stage starts from
        accel = np.diff(before, axis=0) / dt
        stages = np.hstack([X[:-1], before[:-1], accel, np.zeros((len(U), 1))])
        return np.concatenate([stages.ravel(), X[-1], before[-1]])

    def _guess(self, state: np.ndarray, last: np.ndarray, reference: np.ndarray, reference_inputs: np.ndarray,
               obstacles: np.ndarray, wide: bool = False) -> np.ndarray:
        c = self.config
        hint, self._hint = self._hint, None
        start = hint if hint is not None else (self._prev_x, self._prev_u)
        if start[0] is not None and not wide:
            X = np.vstack([start[0][1:], start[0][-1:]])
            U = np.vstack([start[1][1:], start[1][-1:]])
            # the heading is not periodic in the dynamics: the guess continues from the state's
            # own turn (the ego state wraps at ±π, the plan does not)
            X[1:, 2] += 2 * math.pi * round((state[2] - X[1, 2]) / (2 * math.pi))
        else:
            X = reference.copy()
            U = np.asarray(reference_inputs, float).reshape(c.horizon, 2)
        X[0] = state
        self._pass_on_the_right(X, reference, obstacles, 3.0 if wide else 1.0)
        lo, hi = [c.v_min, -c.omega_max], [c.v_max, c.omega_max]
        return np.clip(self._pack(X, np.clip(U, lo, hi), last), self._lbw, self._ubw)

    @staticmethod
    def _oncoming(obstacle: np.ndarray, reference: np.ndarray) -> bool:
        """Walking at the robot: against the reference's direction, within 30 degrees."""
        speed = math.hypot(obstacle[2], obstacle[3])
        if speed < 0.2:
            return False
        heading = reference[0, 2]
        return (obstacle[2] * math.cos(heading) + obstacle[3] * math.sin(heading)) / speed < -math.cos(math.radians(30))

    def _pass_on_the_right(self, X: np.ndarray, reference: np.ndarray, obstacles: np.ndarray, reach: float) -> None:
        """Guessed states near an obstacle's predicted disc and nearly in line with it are moved
        off to its right (as the reference runs). Someone walking straight at the robot is a saddle for the solver (left
        and right are equally good, straight through is infeasible) and, started on it, it
        fails; started on one side, it finds that side."""
        dt = self.config.dt
        for k in range(1, len(X)):
            right = np.array([math.sin(reference[k, 2]), -math.cos(reference[k, 2])])
            for o in obstacles:
                centre = o[:2] + o[2:4] * (k * dt)
                offset = X[k, :2] - centre
                if np.hypot(*offset) < reach * o[4] and abs(offset @ right) < 0.5 * o[4]:
                    X[k, :2] = centre + right * o[4] * 1.5
