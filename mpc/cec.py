"""Receding-horizon certainty-equivalent control (CEC) solved as sequential QPs.

At each step the noise is set to its mean (zero), the unicycle is linearised about a
nominal trajectory — the reference on the first step, then the previous plan shifted by
one step — and the QP of :mod:`mpc.problem` is solved; with ``sqp_iters > 1`` the model is
re-linearised about the QP's solution and solved again (sequential QPs). The first planned
control is applied.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc.backends import QPResult, available_solvers, make_backend
from mpc.plan import Plan
from mpc.problem import TrackingQP, noise_margins, unwrap_headings
from sim.model import step, wrap_angle
from sim.scenario import Scenario, course
from sim.validation import check_int, check_number, check_weight_matrix

__all__ = ["CEC"]

_TWO_PI = 2.0 * math.pi


class CEC:
    """Receding-horizon certainty-equivalent controller, one QP (or a few) per step.

    The controller follows the ``sim`` protocol: ``u = controller(k, x)`` returns the
    control (v, omega) for the measured state ``x`` at step ``k``. The last plan is in
    :attr:`plan`.

    Cost of the horizon (predicted x_t compared with the reference r_{k+t} of the same
    time)::

        Σ_{t=0}^{N-1} γ^t [ (p_{t+1} − r_{t+1})ᵀ Q (p_{t+1} − r_{t+1})
                            + q · wrap(θ_{t+1} − α_{t+1})² + u_tᵀ R u_t ]

    with the last state term multiplied by ``terminal``. The seed's heading term
    q (1 − cos θ̃)² has zero curvature at θ̃ = 0 (it grows like θ̃⁴/4), so a QP model of
    it is flat near the optimum and indefinite past θ̃ = π/3. It is replaced by q θ̃², with
    θ̃ the heading error after unwrapping the reference along the horizon relative to the
    measured heading: the same minimiser and ordering of small errors as the chord
    distance 2(1 − cos θ̃) = θ̃² + O(θ̃⁴), convex, and with a constant Hessian, so P never
    changes and only q, l, u and A's values are updated each step.

    Safety: every predicted position keeps a back-off ``m_t = margin + backoff · σ_t`` from
    the obstacles (tangent half-spaces) and the box, where σ_t is the open-loop standard
    deviation of the position after t noisy steps (:func:`mpc.problem.noise_margins`,
    from the scenario's ``noise_std``). The rows are softened by one slack per step with
    an exact L1 penalty (``slack_penalty``), so every QP is feasible; the inputs are hard.
    If the QP is not solved accurately, it is re-solved by ``rescue_solver``; if that
    fails too, the previous plan shifted by one step is used if its next position is
    safe, else a stop-and-turn; ``plan.fallback`` says which ("rescue", "shifted",
    "stop"; None when the main solver's solution was used).

    Parameters
    ----------
    scenario : Scenario, optional
        Reference, obstacles, limits, noise; :func:`sim.course` by default.
    horizon : int
        N >= 1, predicted steps. Default 9 (4.5 s).
    Q : array_like, (2, 2) or (2,)
        Position weight, symmetric positive definite. Default diag(1, 1).
    q : float
        Heading weight, >= 0. Default 0.01: the tracking error is scored on position,
        and the heading then follows the position plan; a larger q lowers ``error_rot``
        at some cost in ``error_trans``.
    R : array_like, (2, 2) or (2,)
        Control weight, symmetric positive definite. Default diag(0.01, 0.003).
    gamma : float
        Discount in (0, 1]. Default 0.9.
    terminal : float
        Multiplier of the last predicted state's weight, >= 0. Default 20, which stands
        in for the tail beyond the short horizon.
    sqp_iters : int
        Maximum QPs per step, >= 1. Default 2: a second QP is solved only when the first
        solution's states moved more than ``sqp_tol`` from the nominal (about a quarter
        of the steps on the course, mostly around obstacles, where the re-linearised
        half-spaces are less conservative). 1 is the strict one-QP real-time mode.
    sqp_tol : float
        Re-linearise while the QP's predicted states differ from the nominal by more
        than this (max norm over positions in metres and headings in radians), >= 0.
        Default 0.2.
    margin : float
        Extra clearance in metres added to the noise back-off, >= 0. Default 0.
    backoff : float
        κ, the number of noise standard deviations kept from obstacles and the box,
        >= 0. Default 3.75: the next position keeps 3.75 σ, a one-sided risk of about
        1e-4 per step spent at the constraint.
    backoff_steps : int or None
        The back-off grows as the open-loop standard deviation over this many steps and
        then stays (None: grows over the whole horizon). Default 6, about the time to
        turn round in place (π at ω_max): a plan that would stop close to an obstacle and
        turn there, while the noise random-walks it, sees the growing back-off and
        turns earlier. On the course, 2 steps track slightly better but let the robot
        get cornered on paths through an obstacle's centre.
    slack_penalty : float
        ρ, weight of the exact L1 penalty on the constraint slacks, > 0. Default 20,
        above the constraints' multipliers on the course (99th percentile about 7).
    slack_quadratic : float
        μ, weight of an additional ½ μ s² on the slacks, >= 0. Default 1000: a violation
        forced by the noise is met with a multiplier of ρ + μ s rather than a flat ρ,
        which keeps the duals, and OSQP's iteration count, moderate.
    first_step_penalty : float
        Multiplier of ρ and μ for the first predicted step, > 0. Default 10: the first
        step is the one that is executed (and predicted exactly), so its back-off must
        not be traded for tracking later in the horizon.
    solver : str
        ``"osqp"`` (fast path), ``"cvxpy"``, or any installed qpsolvers name; see
        :func:`mpc.available_solvers`.
    linearization_speed : float
        The heading's effect on the predicted positions is linearised at a speed of at
        least this (m/s), >= 0. Default 0.1. At a nominal speed of 0 the linearised
        position does not depend on the heading, so a plan that has stopped in front of
        an obstacle centred on its path cannot see that turning and then driving gets
        it round, and deadlocks. The first predicted step is exact whatever this is.
    solver_options : dict, optional
        Backend settings (OSQP settings, qpsolvers keyword arguments, or cvxpy's
        ``solver=`` and solve options).
    rescue_solver : str or None
        Backend that re-solves a QP the main solver failed on, before the plan
        fallbacks; "auto" (default) is DAQP (an exact active-set solver, ~0.5 ms here)
        with the OSQP fast path when installed, None disables it.

    Raises
    ------
    ValueError
        Naming the parameter and the value, for a horizon < 1, gamma outside (0, 1],
        Q or R not symmetric positive definite or of the wrong shape, negative q,
        terminal, margin or backoff, and non-finite numbers.
    SolverNotFound
        (a ValueError) for an unknown or uninstalled solver, listing the available ones.
    """

    def __init__(
        self,
        scenario: Scenario | None = None,
        horizon: int = 9,
        Q: ArrayLike = (1.0, 1.0),
        q: float = 0.01,
        R: ArrayLike = (0.01, 0.003),
        gamma: float = 0.9,
        terminal: float = 20.0,
        sqp_iters: int = 2,
        sqp_tol: float = 0.2,
        margin: float = 0.0,
        backoff: float = 3.75,
        backoff_steps: int | None = 6,
        slack_penalty: float = 20.0,
        slack_quadratic: float = 1000.0,
        linearization_speed: float = 0.1,
        first_step_penalty: float = 10.0,
        solver: str = "osqp",
        solver_options: dict[str, Any] | None = None,
        rescue_solver: str | None = "auto",
    ) -> None:
        if scenario is None:
            scenario = course()
        if not isinstance(scenario, Scenario):
            raise TypeError(f"scenario must be a sim.Scenario, got {type(scenario).__name__}")
        self.scenario = scenario
        self.horizon = check_int("horizon", horizon, 1)
        self.Q = check_weight_matrix("Q", Q)
        self.R = check_weight_matrix("R", R)
        self.q = check_number("q", q, 0.0)
        self.gamma = check_number("gamma", gamma, 0.0, 1.0, low_open=True)
        self.terminal = check_number("terminal", terminal, 0.0)
        self.sqp_iters = check_int("sqp_iters", sqp_iters, 1)
        self.margin = check_number("margin", margin, 0.0)
        self.backoff = check_number("backoff", backoff, 0.0)
        self.backoff_steps = (
            None if backoff_steps is None else check_int("backoff_steps", backoff_steps, 1)
        )
        self.slack_penalty = check_number("slack_penalty", slack_penalty, 0.0, low_open=True)
        self.slack_quadratic = check_number("slack_quadratic", slack_quadratic, 0.0)
        self.first_step_penalty = check_number(
            "first_step_penalty", first_step_penalty, 0.0, low_open=True
        )
        self.linearization_speed = check_number("linearization_speed", linearization_speed, 0.0)
        self.sqp_tol = check_number("sqp_tol", sqp_tol, 0.0)
        if solver_options is not None and not isinstance(solver_options, dict):
            raise ValueError(f"solver_options must be a dict or None, got {solver_options!r}")

        sc = scenario
        N = self.horizon
        self.dt = sc.dt
        self.margins = noise_margins(
            N,
            sc.noise_std,
            sc.dt,
            max(abs(v) for v in sc.v_range),
            self.margin,
            self.backoff,
            self.backoff_steps,
        )
        self.qp = TrackingQP(
            horizon=N,
            dt=sc.dt,
            obstacles=sc.obstacles,
            bounds=sc.bounds,
            v_range=sc.v_range,
            w_range=sc.w_range,
            Q=self.Q,
            q=self.q,
            R=self.R,
            gamma=self.gamma,
            terminal=self.terminal,
            margins=self.margins,
            slack_penalty=self.slack_penalty,
            slack_quadratic=self.slack_quadratic,
            linearization_speed=self.linearization_speed,
            first_step_penalty=self.first_step_penalty,
        )
        self._u_lo = np.array([sc.v_range[0], sc.w_range[0]])
        self._u_hi = np.array([sc.v_range[1], sc.w_range[1]])
        # One period of the reference, tabulated (references are pure functions of k).
        period = sc.period
        self._ref_table = None if period is None else sc.references(np.arange(period))
        self._offsets = np.arange(1, N + 1)
        self.solver = solver
        self.solver_options = solver_options
        if rescue_solver == "auto":
            rescue_solver = "daqp" if solver == "osqp" and "daqp" in available_solvers() else None
        self.rescue_solver = rescue_solver
        self.reset()

    # ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous plan (the next call starts from the reference).

        The backends are set up afresh, so a run does not depend on the one before it
        (OSQP's workspace carries its adapted step size from solve to solve).
        """
        self.backend = make_backend(self.solver, self.qp, self.solver_options)
        self.rescue = (
            None if self.rescue_solver is None else make_backend(self.rescue_solver, self.qp)
        )
        self.plan: Plan | None = None
        self._z: NDArray[np.float64] | None = None  # last accepted QP solution
        self._y: NDArray[np.float64] | None = None
        self._plan_states: NDArray[np.float64] | None = None
        self._plan_controls: NDArray[np.float64] | None = None
        self._age = 0  # calls since the last accepted plan was made, minus one
        self.fallback_count = 0

    def references(self, k: int) -> NDArray[np.float64]:
        """r_{k+1} ... r_{k+N}, shape (N, 3), headings as the reference gives them."""
        idx = k + self._offsets
        if self._ref_table is not None:
            return self._ref_table[idx % len(self._ref_table)]
        return self.scenario.references(idx)

    def _nominal_from_reference(
        self, x: NDArray[np.float64], refs: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """States [x, r_1 ... r_N] and the reference's feed-forward controls."""
        dt = self.dt
        states = np.vstack([x, refs])
        d = np.diff(states, axis=0)
        v = np.hypot(d[:, 0], d[:, 1]) / dt
        w = d[:, 2] / dt
        controls = np.clip(np.stack([v, w], axis=1), self._u_lo, self._u_hi)
        return states, controls

    def _shifted(
        self, shift: int, x: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The last plan's controls moved ``shift`` steps forward, rolled out from ``x``.

        Returns nominal states (N + 1, 3), controls (N, 2), and the primal and dual
        warm starts (the old solution shifted, its states replaced by the rollout).
        """
        qp = self.qp
        N = self.horizon
        primal, dual = qp.shift_indices(shift)
        z = self._z[primal]
        y = self._y[dual] if self._y is not None else np.zeros(qp.m)
        u, xs, _ = qp.unpack(z)
        # The nominal is the shifted controls rolled out from the measured state: a
        # trajectory of the model itself, starting where the robot actually is, so the
        # first predicted position and its obstacle half-space are exact for the nominal
        # control. Euler headings are a cumulative sum, so the rollout is vectorised.
        dt = self.dt
        states = np.empty((N + 1, 3))
        states[0] = x
        states[1:, 2] = x[2] + dt * np.cumsum(u[:, 1])
        theta = states[:N, 2]
        states[1:, 0] = x[0] + dt * np.cumsum(u[:, 0] * np.cos(theta))
        states[1:, 1] = x[1] + dt * np.cumsum(u[:, 0] * np.sin(theta))
        xs[:] = states[1:]
        return states, u.copy(), z, y

    # ---------------------------------------------------------------------------------
    def __call__(self, k: int, x: ArrayLike) -> NDArray[np.float64]:
        """The control (v, omega) for state ``x`` at step ``k``, shape (2,)."""
        x = np.asarray(x, dtype=float)
        if x.shape != (3,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x must be 3 finite numbers (px, py, theta), got {x.tolist()!r}")
        k = int(k)
        N = self.horizon
        qp = self.qp
        refs = self.references(k).copy()
        refs[:, 2] = unwrap_headings(x[2], refs[:, 2])

        shift = self._age + 1
        if self._z is None or shift >= N:
            states, controls = self._nominal_from_reference(x, refs)
            z0 = qp.pack(controls, states[1:])
            y0 = np.zeros(qp.m)
        else:
            states, controls, z0, y0 = self._shifted(shift, x)

        solve_time = 0.0
        qp_iters = 0
        best: QPResult | None = None
        best_obj = float("nan")
        sqp_step = float("nan")
        result: QPResult | None = None
        for it in range(self.sqp_iters):
            qp.update(x, states, controls, refs)
            result = self.backend.solve(qp, z0, y0)
            solve_time += result.solve_time
            qp_iters += result.iterations
            if not result.success:
                break
            best = result
            best_obj = (
                result.objective + qp.constant_cost()
                if math.isfinite(result.objective)
                else qp.objective(result.z)
            )
            u_new, x_new, _ = qp.unpack(result.z)
            # distance of the solution from the nominal it was linearised about
            sqp_step = float(np.max(np.abs(x_new - states[1:])))
            if sqp_step <= self.sqp_tol or it + 1 == self.sqp_iters:
                break
            states = np.vstack([x, x_new])
            controls = u_new
            z0, y0 = result.z, result.y
        last = result
        fallback = None
        if best is None and self.rescue is not None:
            # the same QP (still at the first iteration's linearisation), another solver
            rescued = self.rescue.solve(qp, z0 if it == 0 else None, None)
            solve_time += rescued.solve_time
            if rescued.success:
                best, fallback, sqp_step = rescued, "rescue", float("nan")
                best_obj = qp.objective(rescued.z)
        if best is not None:
            u_plan, x_plan, slacks = qp.unpack(best.z)
            u_plan = np.clip(u_plan, self._u_lo, self._u_hi)
            plan_states = np.vstack([x, x_plan])
            self._z, self._y = best.z, best.y
            self._plan_states, self._plan_controls = plan_states, u_plan
            self._age = 0
            self.plan = Plan(
                k=k,
                states=plan_states,
                controls=u_plan,
                references=refs,
                slacks=slacks.copy(),
                solver=self.solver,
                status=best.status,
                success=True,
                fallback=fallback,
                sqp_iterations=it + 1,
                qp_iterations=qp_iters,
                solve_time=solve_time,
                objective=best_obj,
                primal_residual=best.primal_residual,
                dual_residual=best.dual_residual,
                sqp_step=sqp_step,
            )
            return u_plan[0].copy()
        return self._fallback(k, x, refs, last, qp_iters, solve_time)

    # ---------------------------------------------------------------------------------
    def _fallback(
        self,
        k: int,
        x: NDArray[np.float64],
        refs: NDArray[np.float64],
        result: QPResult,
        qp_iters: int,
        solve_time: float,
    ) -> NDArray[np.float64]:
        """The previous plan shifted by one step if safe, else stop and turn."""
        N = self.horizon
        sc = self.scenario
        self.fallback_count += 1
        shift = self._age + 1
        mode = "stop"
        if self._plan_controls is not None and shift < N:
            controls = self._plan_controls[shift:]
            u = np.clip(controls[0], self._u_lo, self._u_hi)
            nxt = step(x, u, self.dt)
            here = float(sc.clearance(x[:2]))
            there = float(sc.clearance(nxt[:2]))
            if there >= min(self.margins[0], here):
                mode = "shifted"
                controls = np.vstack([controls, np.repeat(controls[-1:], shift, axis=0)])
        if mode == "stop":
            # Stay in place and turn towards the next reference point.
            d = refs[0, :2] - x[:2]
            target = math.atan2(d[1], d[0]) if np.hypot(*d) > 1e-6 else refs[0, 2]
            w = wrap_angle(target - x[2]) / self.dt
            u = np.clip(np.array([0.0, w]), self._u_lo, self._u_hi)
            rest = np.clip(np.zeros((N - 1, 2)), self._u_lo, self._u_hi)
            controls = np.vstack([u, rest])
        controls = np.clip(controls, self._u_lo, self._u_hi)
        states = np.empty((N + 1, 3))
        states[0] = x
        for t in range(N):  # rare path: a plain rollout
            states[t + 1] = step(states[t], controls[t], self.dt)
        self._age += 1
        self.plan = Plan(
            k=k,
            states=states,
            controls=controls,
            references=refs,
            slacks=np.zeros(N),
            solver=self.solver,
            status=result.status if result is not None else "not solved",
            success=False,
            fallback=mode,
            sqp_iterations=1,
            qp_iterations=qp_iters,
            solve_time=solve_time,
            objective=float("nan"),
            primal_residual=float("nan") if result is None else result.primal_residual,
            dual_residual=float("nan") if result is None else result.dual_residual,
        )
        return controls[0].copy()
