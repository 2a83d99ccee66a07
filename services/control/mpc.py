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

**Every barrier has a slack, the executed step is checked.** Each stage's barriers share one
slack s_k ≥ 0 under an exact L1 penalty (the executed step's `first_slack_factor` times
dearer): where a plan that keeps every barrier exists the solver finds it, and where none does
(someone walks into the robot faster than it can get away) the problem still has a solution,
the plan that breaks them least, instead of a solver lost in an infeasible one. The command
is trusted only if its first step passes the barrier check (`first_step_margin`). When the
solver fails, or its first step would break a barrier, `_fallback` enumerates: the brake, the
previous plan, the solver's own plan and a grid of held commands, each rolled out over the
whole horizon and scored as the solver scores it; the best that keeps the executed step's
barrier is taken (or, when none does, the best of those that break it least), and it becomes
the next solve's warm start. So the robot keeps moving out of the way instead of braking
where it will be walked into, and a failed iterate never seeds the next solve.

Built once (`nlpsol` with `expand=True`: an SX graph, no virtual machine overhead) in a
stage-wise form (see `_build`) for fatrop, the default, whose Riccati recursion makes an
iteration cheap; ipopt takes the same problem. The functions the solver evaluates are then
compiled to C once per machine and cached (`compile`, `_compile`): that halves a solve. Solved warm: the previous solution shifted by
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

import fcntl
import hashlib
import logging
import math
import os
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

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
    first_slack_factor: float = 10.0  # the executed step's barrier slack costs this many times more
    escape_tolerance: float = 0.05  # m²: when no plan keeps the executed step's barrier, those within this of the least broken compete
    tolerance: float = 1e-4
    max_iter: int = 30  # a bound on the worst case: then the previous plan's next step, or a brake
    max_cpu_s: float = 0.05  # ipopt gives up here: a late answer is worth less than a brake
    retry_every: int = 10  # solves between two retries from a fresh guess (each costs an ipopt solve)
    retry_cpu_s: float = 0.006  # the retry's own time limit; it runs only if the solve left this much
    solve_budget_s: float = 0.016  # of this (unfinished, the retry still leaves the next solve its iterate)
    solver: str = "fatrop"  # structure-exploiting (a Riccati recursion per iteration); or "ipopt"
    solver_options: dict = field(default_factory=dict)  # passed on to the solver
    # the problem's functions compiled to C (about half the solve time; see `_compile`):
    # "background" solves interpreted until the library is ready, "wait" compiles before the
    # first solve, "off" never compiles. Without a C compiler it stays interpreted.
    compile: str = "background"
    cache_dir: str | None = None  # compiled libraries; default $CAUSALNAV_CACHE_DIR or ~/.cache/causalnav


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


def _rk4(states: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """unicycle_step for (C, 3) states and (C, 2) commands at once."""
    def f(s):
        return np.stack([u[:, 0] * np.cos(s[:, 2]), u[:, 0] * np.sin(s[:, 2]), u[:, 1]], axis=1)
    k1 = f(states)
    k2 = f(states + dt / 2 * k1)
    k3 = f(states + dt / 2 * k2)
    k4 = f(states + dt * k3)
    return states + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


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
        self._pending = None  # the compiled solver, swapped in before the next solve
        self.compiled = False
        if self.config.compile not in ("off", "wait", "background"):
            raise ValueError(f"compile must be off, wait or background, not {self.config.compile!r}")
        if self.config.compile != "off":
            source = self._generate()
            if self.config.compile == "wait":
                self._load(source)
                self._swap()
            else:
                threading.Thread(target=self._load, args=(source,), name="nmpc-compile", daemon=True).start()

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
            # the barrier of each obstacle on this step, relaxed by the stage's slack: an exact
            # penalty, so a plan that keeps every barrier is found when there is one, and a
            # problem with none (someone walks into the robot faster than it can leave) still
            # has a solution, the plan that breaks them least; the executed step is checked after
            relax = C[k][2]
            # an empty slot reads 1 >= 0: never active (a constant 0 >= 0 would sit on its bound with
            # a zero gradient, a degenerate constraint interior-point solvers stumble over)
            decay = ca.vertcat(*[obs[5, j] * (h(nxt, k + 1, j) - (1 - c.cbf_lambda) * h(S[k], k, j))
                                 + (1 - obs[5, j]) + relax for j in range(M)])
            constrain(decay, 0.0, math.inf, False)
            cost += tracking(k)
            cost += c.r_v * (command[0] - u_ref[0, k]) ** 2 + c.r_omega * (command[1] - u_ref[1, k]) ** 2
            cost += c.r_dv * (C[k][0] * dt) ** 2 + c.r_domega * (C[k][1] * dt) ** 2
            cost += c.slack_weight * (c.first_slack_factor if k == 0 else 1.0) * C[k][2]
        cost += c.q_terminal * tracking(N)

        nlp = {"x": ca.vertcat(*w), "p": ca.vertcat(x0, u_last, ca.vec(ref), ca.vec(u_ref), ca.vec(obs)),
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
        # the retry from a fresh guess (see solve) goes to ipopt: slower, but surer from afar
        retry = {**ipopt, "ipopt": {**ipopt["ipopt"], "max_cpu_time": c.retry_cpu_s}}
        self._main = (c.solver, fatrop if c.solver == "fatrop" else ipopt)
        self._solver = ca.nlpsol("nmpc_cbf", c.solver, nlp, self._main[1])
        self._retry_solver = ca.nlpsol("nmpc_cbf_retry", "ipopt", nlp, retry)
        self._lbw, self._ubw = np.array(lbw), np.array(ubw)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)

    # --- compiled functions ---------------------------------------------------------------
    def _generate(self) -> str:
        """The C source of the main solver's functions: the objective, the constraints and the
        derivatives it evaluates. (The retry's ipopt asks for other ones; it runs seldom and
        within its own time limit, so it stays interpreted.)"""
        import casadi as ca

        generator = ca.CodeGenerator("nmpc_cbf.c", {"with_header": False})
        generator.add(self._solver.oracle())  # "nlp": a library loads as an NLP through it
        for name in self._solver.get_function():
            generator.add(self._solver.get_function(name))
        with tempfile.TemporaryDirectory() as tmp:
            return Path(generator.generate(tmp + os.sep)).read_text()

    def _compile(self, source: str) -> Path | None:
        """The source compiled once into a shared library in the cache, named by its hash (a
        changed problem compiles anew; the same one, in any process, is reused). Interpreted,
        an iteration spends more than half its time evaluating these functions. A lock file
        keeps two processes from compiling the same library at once. None where it fails."""
        cache = Path(self.config.cache_dir or os.environ.get("CAUSALNAV_CACHE_DIR")
                     or Path.home() / ".cache" / "causalnav") / "control"
        library = cache / f"nmpc_cbf-{hashlib.sha256(source.encode()).hexdigest()[:16]}.so"
        try:
            cache.mkdir(parents=True, exist_ok=True)
            with open(library.with_suffix(".lock"), "w") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)
                if library.exists():
                    return library
                started = time.monotonic()
                with tempfile.TemporaryDirectory() as tmp:
                    c_file, partial = Path(tmp) / "nmpc_cbf.c", Path(tmp) / "nmpc_cbf.so"
                    c_file.write_text(source)
                    # -O1: most of -O2's speed for this straight-line code, in a fraction of its time
                    subprocess.run([os.environ.get("CC", "cc"), "-O1", "-shared", "-fPIC", str(c_file), "-o", str(partial)],
                                   check=True, capture_output=True, timeout=900)
                    os.replace(partial, library)
                log.info("compiled the NMPC's functions in %.0f s: %s", time.monotonic() - started, library)
                return library
        except (OSError, subprocess.SubprocessError) as exc:
            detail = exc.stderr.decode(errors="replace")[-500:] if isinstance(exc, subprocess.CalledProcessError) else exc
            log.warning("the NMPC stays interpreted: compiling its functions failed (%s)", detail)
            return None

    def _load(self, source: str) -> None:
        """Compile (or find) the library and build the main solver on it; swapped in by `_swap`."""
        import casadi as ca

        library = self._compile(source)
        if library is None:
            return
        plugin, options = self._main
        try:
            self._pending = ca.nlpsol("nmpc_cbf", plugin, str(library), {k: v for k, v in options.items() if k != "expand"})
        except RuntimeError as exc:
            log.warning("the NMPC stays interpreted: loading %s failed (%s)", library, exc)

    def _swap(self) -> None:
        if self._pending is not None:
            self._solver, self._pending = self._pending, None
            self.compiled = True

    # --- a solve --------------------------------------------------------------------------
    def solve(self, state, last_command, reference: np.ndarray, reference_inputs: np.ndarray,
              obstacles: np.ndarray) -> Solution:
        """state (x, y, θ), last_command (v, ω), reference (N + 1, 3) x, y, θ at k·dt from now,
        reference_inputs (N, 2), obstacles (≤ max_obstacles, 5) x, y, vx, vy, d_safe."""
        c = self.config
        N, M = c.horizon, c.max_obstacles
        self._swap()  # the same problem, compiled: the warm start carries over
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
        p = np.concatenate([state, last, reference.ravel(), np.asarray(reference_inputs, float).ravel(),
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
        return self._fallback(state, last, reference, np.asarray(reference_inputs, float).reshape(N, 2), obstacles, why,
                              solve_ms, iterations, U if converged else None)

    def _fallback(self, state: np.ndarray, last: np.ndarray, reference: np.ndarray, reference_inputs: np.ndarray,
                  obstacles: np.ndarray, why: str, solve_ms: float, iterations: int,
                  solver_plan: np.ndarray | None = None) -> Solution:
        """No trusted solution: the best of a few whole-horizon plans, found by enumeration
        rather than by a solver that has just failed. The candidates are the brake to
        standstill, the previous plan's remainder, the solver's own plan (when it converged
        but its first step broke a barrier), the reference's commands, and each of a grid of
        target commands (speed x turn rate) approached within the acceleration limits and
        held; each is rolled out over the horizon and scored as the solver would score it —
        tracking, and barrier violations weighted like its slacks. The executed step comes
        first: the plan is the best scored of those that keep its barrier, or, when none does,
        of those that break it (nearly) least.
        So the robot keeps moving out of someone's way, round a corner or backwards, instead
        of braking where they will walk into it; and the plan taken is the next solve's warm
        start, a start that keeps the barriers where the failed iterate did not."""
        c = self.config
        N = c.horizon
        targets = np.stack(np.meshgrid(np.linspace(c.v_min, c.v_max, 7), np.linspace(-c.omega_max, c.omega_max, 9)),
                           axis=-1).reshape(-1, 1, 2)
        plans = {"brake": np.zeros((1, N, 2)), "the reference's commands": np.asarray(reference_inputs, float)[None]}
        if self._prev_u is not None:
            plans["the previous plan's next step"] = np.vstack([self._prev_u[1:], self._prev_u[-1:]])[None]
        if solver_plan is not None:
            plans["the solver's plan"] = solver_plan[None]
        labels = [name for name in plans]
        sequences = np.concatenate([np.broadcast_to(v, (1, N, 2)) for v in plans.values()]
                                   + [np.broadcast_to(targets, (len(targets), N, 2))])
        X, U = self._roll_out(state, last, sequences)
        first, later = self._barrier_conditions(X, obstacles)
        score = self._tracking(X, U, reference, reference_inputs)
        score += c.slack_weight * (c.first_slack_factor * np.maximum(0.0, -first) + np.maximum(0.0, -later).sum(1))
        # the executed step first: among the plans that keep its barrier (or, when none does,
        # those within 0.01 m² of the least broken), the best scored
        floor = -1e-3 if first.max() >= -1e-3 else first.max() - self.config.escape_tolerance
        best = int(np.argmin(np.where(first >= floor, score, np.inf)))
        command, margin = U[best, 0], float(first[best])
        self._prev_x, self._prev_u, self._warm, self._hint = X[best], U[best], None, None
        if margin < -1e-3:
            kind = "escaping (no command keeps every barrier)"
        elif best < len(labels):
            kind = "braking" if labels[best] == "brake" else labels[best]
        else:
            kind = "evading" if len(obstacles) else "a sampled command"
        return Solution((float(command[0]), float(command[1])), False, f"{kind}: {why}", solve_ms, iterations,
                        X[best], U[best], min_barrier=margin)

    def _roll_out(self, state: np.ndarray, last: np.ndarray, sequences: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(C, N, 2) wanted commands → (C, N + 1, 3) poses and the (C, N, 2) commands really
        given, each within the speed limits and one step's acceleration of the one before."""
        c = self.config
        lo, hi = np.array([c.v_min, -c.omega_max]), np.array([c.v_max, c.omega_max])
        reach = np.array([c.a_max * c.dt, c.alpha_max * c.dt])
        count, N = sequences.shape[:2]
        X = np.empty((count, N + 1, 3))
        U = np.empty((count, N, 2))
        X[:, 0] = state
        u = np.broadcast_to(last, (count, 2))
        for k in range(N):
            u = np.clip(np.clip(sequences[:, k], u - reach, u + reach), lo, hi)
            U[:, k] = u
            X[:, k + 1] = _rk4(X[:, k], u, c.dt)
        return X, U

    def _barrier_conditions(self, X: np.ndarray, obstacles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For (C, N + 1, 3) rolled-out poses: the worst obstacle's h(x_{k+1}) − (1 − λ)·h(x_k)
        on the executed step (C,) and on each later one (C, N − 1)."""
        count, steps = X.shape[:2]
        if not len(obstacles):
            return np.full(count, math.inf), np.full((count, steps - 2), math.inf)
        t = np.arange(steps) * self.config.dt
        centres = obstacles[:, None, :2] + obstacles[:, None, 2:4] * t[None, :, None]  # (M, N + 1, 2)
        h = ((X[:, None, :, :2] - centres[None]) ** 2).sum(-1) - obstacles[None, :, 4, None] ** 2
        worst = (h[:, :, 1:] - (1 - self.config.cbf_lambda) * h[:, :, :-1]).min(axis=1)  # (C, N)
        return worst[:, 0], worst[:, 1:]

    def _tracking(self, X: np.ndarray, U: np.ndarray, reference: np.ndarray, reference_inputs: np.ndarray) -> np.ndarray:
        """The solver's tracking and input cost, for (C, ...) rolled-out plans."""
        c = self.config
        weights = np.ones(c.horizon + 1)
        weights[0], weights[-1] = 0.0, c.q_terminal  # x_0 is the state: the same for all
        position = ((X[:, :, :2] - reference[None, :, :2]) ** 2).sum(-1)
        heading = 2 * (1 - np.cos(X[:, :, 2] - reference[None, :, 2]))
        inputs = c.r_v * (U[:, :, 0] - reference_inputs[None, :, 0]) ** 2 \
            + c.r_omega * (U[:, :, 1] - reference_inputs[None, :, 1]) ** 2
        return ((c.q_xy * position + c.q_heading * heading) * weights).sum(1) + inputs.sum(1)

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
