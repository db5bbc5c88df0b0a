"""Receding-horizon certainty-equivalent control (CEC) solved as sequential QPs.

At each step the noise is set to its mean (zero), the unicycle is linearised about a
nominal trajectory — the reference on the first step, then the previous plan shifted by
one step — and the QP of :mod:`mpc.qp` is solved; with ``sqp_iters > 1`` the model is
re-linearised about the QP's solution and solved again (sequential QPs). The first planned
control is applied.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import ndtr

from mpc.backends import Backend, QPResult, available_solvers, make_backend
from mpc.backoff import first_backoff, position_std
from mpc.exceptions import SolverNotFound
from mpc.linearize import unwrap_headings
from mpc.plan import Fallback, Plan
from mpc.qp import TrackingQP
from mpc.settings import CECSettings
from mpc.window import ReferenceWindow
from sim.escape import escape_margins, escape_sequences
from sim.model import wrap_angle
from sim.scenario import Scenario, course

__all__ = ["CEC"]

#: A later SQP iteration is not started with fewer solver iterations left in the step's
#: ``iteration_budget`` (OSQP checks termination every 5; warm-started QPs mostly converge
#: in 15-30).
_MIN_QP_ITERATIONS = 25

#: Below this distance (m) from the next reference point the stop fallback turns to the
#: reference's heading instead of towards the point.
_NEAR_POINT = 1e-6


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
    changes and only the linear cost, the bounds and A's values are updated each step.

    Safety, by a risk budget per run. Every predicted position keeps a back-off

        m_t = margin + κ₁ σ_1 + backoff · √(σ_t² − σ_1²),   t = 1 ... N,

    from the obstacles (tangent half-spaces) and the walls, σ_t the open-loop standard
    deviation of the position after t noisy steps (:func:`mpc.backoff.position_std`,
    from the scenario's ``noise_std``, growing over ``backoff_steps``). ``margin`` is a
    floor over the solver's tolerance, so that noise-free runs do not touch an obstacle.

    * Per step: the next position is predicted exactly (x_k is measured, the first step
      of the model is exact in the control), and one step's position noise must carry it
      κ₁ σ_1 across the tangent line of an obstacle (or a wall) to hit it, so when the
      first step's back-off is met, P(collision at k + 1 | x_k) <= Φ(−κ₁) per obstacle
      or wall near it. The controller books the bound of the step it executes,
      p_k = Σ_j Φ(−d_j / σ_1) over all obstacles and walls (:meth:`step_risk`), in
      :attr:`risk_spent` (S_k).
    * Per run: with the budget Δ = ``risk``, step k may spend δ_k = (Δ − S_k) / H,
      H = ``risk_steps``, and κ₁ = Φ⁻¹(1 − δ_k) (capped at ``max_backoff``). Then
      S_{k+1} − Δ <= (S_k − Δ)(1 − c/H) <= 0 for c <= H constraints at their back-off,
      so S stays <= Δ over a run of any length, and by the union bound over the steps
      P(any collision in the run) <= E[Σ_k p_k] <= Δ. A run that lingers near an
      obstacle spends its budget, and its back-off grows (δ_k shrinks) for the rest of
      the run; one that passes by spends little. The guarantee assumes the model
      (Gaussian noise of ``noise_std``, the Euler unicycle) and holds while every
      first-step back-off is met. The executed step meets it whenever the robot starts
      the step outside it: a QP solution whose first step would enter it (the rows are
      soft, and a tracking error grown large, e.g. after turning in place, can outbid
      the slack penalty) has its speed cut to the fastest that keeps it, turning as
      planned (``plan.fallback`` "slowed"). When the noise has pushed the robot inside it and it
      cannot get out in one step (v >= 0: it cannot back away, and turning in place
      does not move it), that step spends more than δ_k, which the account records
      (``step_info()["risk"]``) and the later steps pay for.
    * The later steps' term backoff · √(σ_t² − σ_1²) keeps room for where the noise may
      have moved the robot by then, so the plans made then can still meet κ₁ σ_1 (they
      are re-made every step; they are not the risk). It is what makes a plan that must
      stop or turn in place (the noise then random-walks it, uncorrected) do so further
      from the obstacle: its standing positions carry the back-off of the later steps.

    The rows are softened by one slack per step with an exact L1 penalty
    (``slack_penalty``, ``first_step_penalty`` times heavier on the first step), so every
    QP is feasible; the inputs are hard.

    Time per step, bounded: the QPs of a step share ``iteration_budget`` solver
    iterations (a second SQP iteration gets what the first left). A QP that stops at
    the solver's cap within 10 times its tolerances (OSQP's "solved inaccurate") is used
    when its first step, the one executed, keeps m_1 exactly (``accept_inaccurate``;
    its later steps are re-planned at the next step), and ends the step's SQP
    iterations. A first QP that stops short of that continues from its iterate with
    the rest of the budget. If the QP is still not solved, it is re-solved by
    ``rescue_solver``; if that fails too, the previous plan shifted by one
    step is used if its next position keeps m_1 (or does not come closer when the robot
    is already inside it), else a stop-and-turn that drives away from the obstacle when
    the robot is inside m_1 and facing away; ``plan.fallback`` says which ("rescue",
    "shifted", "stop"; None when the main solver's solution was used).

    Last, the escape check (``escape_steps``, ``escape_backoff``): when the noise has
    pushed the robot inside m_1, whatever the control came from, its plan is rolled out
    exactly for a few steps, and if that leaves the robot lingering where the noise of
    those steps can push it into an obstacle, the best of a small set of escape
    sequences (turn away, drive off) is executed instead ("escape"). This is what the
    per-step bound above cannot do on its own: a plan that stops and turns in place
    spends little per step by the first-step test (standing still does not move the
    robot) while the noise random-walks it in.

    Parameters
    ----------
    scenario : Scenario, optional
        Reference, obstacles, limits, noise; :func:`sim.course` by default.
    settings : CECSettings, optional
        Weights, horizon, safety and solver settings (:class:`mpc.CECSettings`, whose
        docstring explains every default); the defaults when None.
    **overrides
        Any field of :class:`mpc.CECSettings` by keyword (``horizon=12``), overriding
        ``settings``.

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
        settings: CECSettings | None = None,
        **overrides: Any,
    ) -> None:
        if scenario is None:
            scenario = course()
        if not isinstance(scenario, Scenario):
            raise TypeError(f"scenario must be a sim.Scenario, got {type(scenario).__name__}")
        if settings is None:
            settings = CECSettings()
        elif not isinstance(settings, CECSettings):
            raise TypeError(f"settings must be an mpc.CECSettings, got {settings!r}")
        if overrides:
            settings = settings.replace(**overrides)
        self.settings = settings
        self.scenario = scenario
        solver = settings.solver
        rescue_solver = settings.rescue_solver
        cost, safety, slacks = settings.cost, settings.safety, settings.slacks

        sc = scenario
        N = cost.horizon
        self.dt = sc.dt
        # σ_t of the predicted positions; σ_p of one step's position noise
        self._sigma = position_std(
            N, sc.noise_std, sc.dt, max(abs(v) for v in sc.v_range), safety.backoff_steps
        )
        self._sigma_step = max(float(sc.noise_std[0]), float(sc.noise_std[1]))
        self._spread = np.sqrt(np.maximum(self._sigma**2 - self._sigma[0] ** 2, 0.0))
        self.margins = self.margins_for(self.first_backoff(0.0))
        #: (C, H, 2) control sequences the escape check may take instead of the plan
        escape_steps = settings.escape.escape_steps
        self.escape_candidates = (
            None if escape_steps is None else escape_sequences(sc, escape_steps)
        )
        self._qp_args = dict(
            horizon=N,
            dt=sc.dt,
            obstacles=sc.obstacles,
            bounds=sc.bounds,
            v_range=sc.v_range,
            w_range=sc.w_range,
            Q=cost.Q,
            q_heading=cost.q,
            R=cost.R,
            gamma=cost.gamma,
            terminal=cost.terminal,
            margins=self.margins,
            slack_penalty=slacks.slack_penalty,
            slack_quadratic=slacks.slack_quadratic,
            linearization_speed=settings.sqp.linearization_speed,
            first_step_penalty=slacks.first_step_penalty,
        )
        self.qp = TrackingQP(**self._qp_args)
        self._u_lo = np.array([sc.v_range[0], sc.w_range[0]])
        self._u_hi = np.array([sc.v_range[1], sc.w_range[1]])
        self._bounds = tuple(float(b) for b in sc.bounds)
        self._obstacle_x = np.ascontiguousarray(sc.obstacles[:, 0], dtype=float)
        self._obstacle_y = np.ascontiguousarray(sc.obstacles[:, 1], dtype=float)
        self._radii = np.ascontiguousarray(sc.obstacles[:, 2], dtype=float)
        self._distance_buffer = np.empty(4 + len(sc.obstacles))
        # One period of the reference, tabulated (references are pure functions of k).
        period = sc.period
        self._ref_table = None if period is None else sc.references(np.arange(period))
        self._offsets = np.arange(1, N + 1)
        #: the steps k the controller may be called at (the reference it reads validated)
        self.window = ReferenceWindow(sc, N)
        if isinstance(solver, Backend):
            self._backend_object: Backend | None = solver
            solver = solver.name
        elif isinstance(solver, str):
            self._backend_object = None
        else:
            raise TypeError(
                f"solver must be a backend name (str) or an mpc.backends.Backend, got {solver!r}"
            )
        self.solver = solver
        if rescue_solver == "auto":
            rescue_solver = "daqp" if solver == "osqp" and "daqp" in available_solvers() else None
        elif rescue_solver is not None and rescue_solver not in available_solvers():
            raise SolverNotFound(rescue_solver, available_solvers(), parameter="rescue_solver")
        self.rescue_solver = rescue_solver
        self.reset()

    # ---------------------------------------------------------------------------------
    def identity(self) -> dict[str, Any]:
        """What identifies this controller's behaviour, for certification records.

        Every settings field flat (:meth:`CECSettings.as_dict`), with ``solver`` and
        ``rescue_solver`` resolved to the backends' names, the time step ``dt``, the
        start-of-run back-offs ``margins``, the ``escape_candidates`` and the fresh
        controller's ``plan`` (None), ``fallback_count`` (0) and ``risk_spent`` (0.0):
        the same keys and values :func:`sim.certify.controller_settings` read from the
        CEC's attributes before the settings were grouped, so a certification recorded
        then resumes. Depends on the settings and the scenario only, not on the runs.
        """
        out = {k: v for k, v in self.settings.as_dict().items() if k not in ("solver",)}
        out.update(
            solver=self.solver,
            rescue_solver=self.rescue_solver,
            dt=self.dt,
            margins=self.margins_for(self.first_backoff(0.0)),
            escape_candidates=self.escape_candidates,
            plan=None,
            fallback_count=0,
            risk_spent=0.0,
        )
        return out

    def reset(self) -> None:
        """Forget the previous run: plan, warm starts and the risk account.

        The backends are set up afresh, so a run does not depend on the one before it
        (OSQP's workspace carries its adapted step size from solve to solve). The QP's
        data is rebuilt too: OSQP scales the problem from the data it is set up with, so
        setting it up from the previous run's last QP would change every iterate after.
        """
        self.qp = TrackingQP(**self._qp_args)
        if self._backend_object is not None:
            self.backend = self._backend_object
            self.backend.reset(self.qp)
        else:
            self.backend = make_backend(self.solver, self.qp, self.settings.sqp.solver_options)
        self.rescue = (
            None if self.rescue_solver is None else make_backend(self.rescue_solver, self.qp)
        )
        self.plan: Plan | None = None
        # the last accepted QP solution, primal and dual (warm starts of the next step)
        self._primal: NDArray[np.float64] | None = None
        self._dual: NDArray[np.float64] | None = None
        self._plan_states: NDArray[np.float64] | None = None
        self._plan_controls: NDArray[np.float64] | None = None
        self._age = 0  # calls since the last accepted plan was made, minus one
        self.fallback_count = 0
        self.risk_spent = 0.0
        self._info: dict[str, bool | int | float | str] = {}

    # ---------------------------------------------------------------------------------
    def first_backoff(self, spent: float) -> float:
        """κ₁, the next step's back-off in standard deviations, after ``spent`` risk.

        :func:`mpc.backoff.first_backoff` with this controller's ``risk``,
        ``risk_steps``, ``max_backoff`` and ``backoff``.
        """
        s = self.settings.safety
        return first_backoff(s.risk, s.risk_steps, s.max_backoff, s.backoff, spent=spent)

    def margins_for(self, first_backoff: float) -> NDArray[np.float64]:
        """The back-off m_t, t = 1 ... N, for a next-step back-off of κ₁ deviations.

        ``m_t = margin + κ₁ σ_1 + backoff · √(σ_t² − σ_1²)``
        (:func:`mpc.backoff.noise_margins`).
        """
        s = self.settings.safety
        return s.margin + first_backoff * self._sigma[0] + s.backoff * self._spread

    def step_risk(self, position: ArrayLike) -> float:
        """Bound on the probability that one step's noise puts ``position`` in collision.

        Σ over obstacles and walls of Φ(−d / σ_p), d the distance to each (negative
        inside), σ_p the position noise's largest standard deviation: for each obstacle
        the noise must cross the tangent line at the nearest point, a half-plane that
        holds the disc. Without noise, the number of obstacles and walls at d <= 0.
        """
        p = np.asarray(position, dtype=float)
        d = self._distances(float(p[0]), float(p[1]))
        if self._sigma_step == 0.0:
            return float(np.count_nonzero(d <= 0.0))
        return float(np.sum(ndtr(-d / self._sigma_step)))

    def _distances(self, px: float, py: float) -> NDArray[np.float64]:
        """Signed distances of the point (px, py) to the four walls, then each obstacle.

        ``scenario.clearance`` is their minimum; written out for one point, as every
        step asks for a few (about 2 µs instead of 9).
        """
        xmin, xmax, ymin, ymax = self._bounds
        d = self._distance_buffer
        d[0], d[1], d[2], d[3] = px - xmin, xmax - px, py - ymin, ymax - py
        if len(d) > 4:
            np.subtract(
                np.hypot(px - self._obstacle_x, py - self._obstacle_y), self._radii, out=d[4:]
            )
        return d.copy()

    def _first_keep(self) -> float:
        """m_1 − ``margin``: the clearance the executed step keeps (κ₁ σ_1 + the floor's
        share left after the solver's tolerance)."""
        return float(self.margins[0]) - self.settings.safety.margin

    def _slowed(
        self, x: NDArray[np.float64], u: NDArray[np.float64], here: float, there: float
    ) -> float | None:
        """A speed for control ``u`` whose next position keeps m_1, when ``u``'s does not.

        Only when the robot starts the step outside m_1 (less the floor) and ``u`` would
        take it inside: the fastest of 8 speeds from ``u``'s towards standing still that
        keeps it (standing still does; if the speed limits exclude it, the one that
        keeps the most clearance). None when ``u`` may stand. ``here`` and ``there`` are
        the clearances of the robot and of ``u``'s next position.
        """
        keep = self._first_keep()
        if here < keep:
            return None  # inside already: the escape check's domain
        if there >= keep:
            return None
        stand = min(max(0.0, self._u_lo[0]), self._u_hi[0])
        speeds = np.linspace(float(u[0]), stand, 9)[1:]
        heading = np.array([math.cos(x[2]), math.sin(x[2])])
        clear = self.scenario.clearance(x[:2] + self.dt * speeds[:, None] * heading)
        ok = clear >= keep
        return float(speeds[int(np.argmax(ok))] if ok.any() else speeds[int(np.argmax(clear))])

    def _clearance(self, px: float, py: float) -> float:
        """``scenario.clearance`` of the point (px, py), as a float."""
        return float(self._distances(px, py).min())

    def _next_position(self, x: NDArray[np.float64], speed: float) -> tuple[float, float]:
        """The exact noise-free next position from state ``x`` at ``speed`` (clipped)."""
        v = min(max(float(speed), self._u_lo[0]), self._u_hi[0]) * self.dt
        theta = float(x[2])
        return float(x[0]) + v * math.cos(theta), float(x[1]) + v * math.sin(theta)

    def step_info(self) -> dict[str, bool | int | float | str]:
        """Diagnostics of the last call, the same keys at every call.

        ``status`` (the last QP's), ``fallback`` ("" when the main solver's solution was
        used), ``rescued``, ``inaccurate`` (an inaccurate QP solution was used, see
        ``accept_inaccurate``), ``sqp_iterations``, ``qp_iterations``, ``solve_time`` (s),
        ``max_slack`` (m), ``backoff`` (κ₁ of this step), ``risk`` (the executed step's
        collision bound, :meth:`step_risk` of its predicted position) and ``risk_spent``
        (the sum of ``risk`` over the run so far).
        """
        return dict(self._info)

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
        primal, dual = qp.shift_indices(shift)
        z = self._primal[primal]
        y = self._dual[dual] if self._dual is not None else np.zeros(qp.layout.n_rows)
        u, xs, _ = qp.unpack(z)
        # The nominal is the shifted controls rolled out from the measured state: a
        # trajectory of the model itself, starting where the robot actually is, so the
        # first predicted position and its obstacle half-space are exact for the nominal
        # control.
        states = self._rollout(x, u)
        xs[:] = states[1:]
        return states, u.copy(), z, y

    def _rollout(
        self, x: NDArray[np.float64], controls: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """States x, x_1 ... x_N of the Euler model under ``controls``, headings unwrapped.

        Euler headings are a cumulative sum, and positions then too: vectorised.
        """
        dt = self.dt
        n = len(controls)
        states = np.empty((n + 1, 3))
        states[0] = x
        states[1:, 2] = x[2] + dt * np.cumsum(controls[:, 1])
        theta = states[:n, 2]
        states[1:, 0] = x[0] + dt * np.cumsum(controls[:, 0] * np.cos(theta))
        states[1:, 1] = x[1] + dt * np.cumsum(controls[:, 0] * np.sin(theta))
        return states

    def _solve(
        self,
        backend: Backend,
        warm_primal: NDArray[np.float64] | None,
        warm_dual: NDArray[np.float64] | None,
        limit: int | None = None,
    ) -> QPResult:
        """``backend.solve`` with every way it can fail turned into a failed QPResult.

        ``limit`` caps the backend's iterations (``Backend.limit_iterations``, when the
        backend has it; None restores its own cap).

        An exception, a missing, wrong-sized or non-finite primal solution all give
        ``success=False`` with a status saying what happened; a wrong-sized or
        non-finite dual is dropped (it only warm-starts). The caller then takes the one
        path of a failed solve: recorded status, rescue, plan fallback.
        """
        qp = self.qp
        t0 = time.perf_counter()
        try:
            limit_iterations = getattr(backend, "limit_iterations", None)
            if limit_iterations is not None:
                limit_iterations(limit)
            result = backend.solve(qp, warm_primal, warm_dual)
        except Exception as exc:  # a backend fault must not end the run
            return QPResult(
                None,
                None,
                f"error: {type(exc).__name__}: {exc}",
                False,
                0,
                time.perf_counter() - t0,
            )
        if not isinstance(result, QPResult):
            return QPResult(
                None,
                None,
                f"error: the backend returned {type(result).__name__}, not a QPResult",
                False,
                0,
                time.perf_counter() - t0,
            )
        z = result.primal
        problem = None
        if z is None:
            problem = "no solution"
        else:
            z = np.asarray(z, dtype=float)
            if z.shape != (qp.layout.n_variables,):
                problem = f"solution of shape {z.shape}, expected ({qp.layout.n_variables},)"
            elif not np.isfinite(z).all():
                problem = "non-finite solution"
        y = result.dual
        if y is not None:
            y = np.asarray(y, dtype=float)
            if y.shape != (qp.layout.n_rows,) or not np.isfinite(y).all():
                y = None
        if problem is not None:
            status = result.status if not result.success else "solved"
            return replace(
                result, primal=None, dual=None, success=False, status=f"{status} ({problem})"
            )
        if z is result.primal and y is result.dual:
            return result
        return replace(result, primal=z, dual=y)

    def _checked(self, x: NDArray[np.float64], result: QPResult) -> QPResult:
        """``result``, failed unless it is accurate or may be used inaccurate.

        An inaccurate solution is used (``accept_inaccurate``) only when its first
        control keeps the exact next position at the first back-off m_1 or further
        (less the ``margin`` floor that covers the solver's tolerance).
        """
        if not result.success or result.accurate:
            return result
        if not self.settings.sqp.accept_inaccurate:
            return replace(result, success=False)
        u = self.qp.layout.variables.controls.view(result.primal)[0]
        if self._clearance(*self._next_position(x, u[0])) >= self._first_keep():
            return result
        return replace(result, success=False, status=f"{result.status} (first step inside m_1)")

    # ---------------------------------------------------------------------------------
    def __call__(self, k: int, x: ArrayLike) -> NDArray[np.float64]:
        """The control (v, omega) for state ``x`` at step ``k``, shape (2,)."""
        x = np.asarray(x, dtype=float)
        if x.shape != (3,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x must be 3 finite numbers (px, py, theta), got {x.tolist()!r}")
        k = self.window.check_step(k)
        N = self.settings.cost.horizon
        qp = self.qp
        refs = self.references(k).copy()
        refs[:, 2] = unwrap_headings(x[2], refs[:, 2])
        kappa = self.first_backoff(self.risk_spent)
        here = self._clearance(float(x[0]), float(x[1]))  # of the measured position
        self.margins = self.margins_for(kappa)
        qp.set_margins(self.margins)

        shift = self._age + 1
        if self._primal is None or shift >= N:
            states, controls = self._nominal_from_reference(x, refs)
            z0 = qp.pack(controls, states[1:])
            y0 = np.zeros(qp.layout.n_rows)
        else:
            states, controls, z0, y0 = self._shifted(shift, x)

        solve_time = 0.0
        qp_iters = 0
        best: QPResult | None = None
        best_obj = float("nan")
        sqp_step = float("nan")
        result: QPResult | None = None
        sqp = self.settings.sqp
        budget = sqp.iteration_budget
        for it in range(sqp.sqp_iters):
            qp.update(x, states, controls, refs)
            limit = None if budget is None or it == 0 else budget - qp_iters
            result = self._checked(x, self._solve(self.backend, z0, y0, limit))
            solve_time += result.solve_time
            qp_iters += result.iterations
            left = None if budget is None else budget - qp_iters
            if (
                it == 0
                and not result.success
                and result.primal is not None
                and left is not None
                and left >= _MIN_QP_ITERATIONS
            ):
                # stopped short of a usable solution: the rest of the budget on the same
                # solver, from where it stopped, before the rescue solver
                more = self._checked(x, self._solve(self.backend, result.primal, result.dual, left))
                solve_time += more.solve_time
                qp_iters += more.iterations
                result = replace(more, status=f"{result.status}, continued: {more.status}")
            if not result.success:
                break
            best = result
            u_new, x_new, _ = qp.unpack(result.primal)
            # distance of the solution from the nominal it was linearised about
            sqp_step = float(np.max(np.abs(x_new - states[1:])))
            if (
                sqp_step <= sqp.sqp_tol
                or it + 1 == sqp.sqp_iters
                or not result.accurate  # it stopped at the cap: no more QPs this step
                or (budget is not None and budget - qp_iters < _MIN_QP_ITERATIONS)
            ):
                break
            states = np.vstack([x, x_new])
            controls = u_new
            z0, y0 = result.primal, result.dual
        last = result
        fallback = None
        if best is not None:  # (the cost's constant term is the same for every iteration)
            best_obj = (
                best.objective + qp.constant_cost()
                if math.isfinite(best.objective)
                else qp.objective(best.primal)
            )
        if best is None and self.rescue is not None:
            # the same QP (still at the first iteration's linearisation), another solver
            rescued = self._solve(self.rescue, z0 if it == 0 else None, None)
            solve_time += rescued.solve_time
            if rescued.success:
                best, fallback, sqp_step = rescued, Fallback.RESCUE, float("nan")
                best_obj = qp.objective(rescued.primal)
        speed = None
        if best is not None:
            u_first = np.clip(qp.unpack(best.primal)[0][0], self._u_lo, self._u_hi)
            there = self._clearance(*self._next_position(x, u_first[0]))
            speed = self._slowed(x, u_first, here, there)
            if speed is None and not self._first_step_safe(u_first, here, there):
                # Inside m_1 already, the QP traded the first step's clearance floor for
                # later steps (its rows are soft): never execute that; the fallbacks keep
                # the position or move away.
                last, best = replace(best, status=f"{best.status}; first step unsafe"), None
        if best is None:
            return self._fallback(k, x, refs, last, qp_iters, solve_time, kappa, here)
        if fallback is not None:  # the main solver's failure, then the rescue's status
            status = f"{last.status}; {self.rescue_solver}: {best.status}"
        elif last is not best:  # a later SQP iteration failed: the earlier one is used
            status = f"{best.status}; SQP iteration {it + 1}: {last.status}"
        else:
            status = best.status
        u_plan, x_plan, slacks = qp.unpack(best.primal)
        u_plan = np.clip(u_plan, self._u_lo, self._u_hi)
        rescued = fallback is Fallback.RESCUE
        if speed is not None:
            # The QP paid the first step's slack to enter the back-off (a large tracking
            # error can outbid its penalty): the executed step keeps it, turning as planned.
            status = f"{status}; first step slowed ({u_plan[0, 0]:.3f} -> {speed:.3f} m/s)"
            u_plan[0, 0] = speed
            fallback = Fallback.SLOWED
        plan_states = np.vstack([x, x_plan])
        self._primal, self._dual = best.primal, best.dual
        self._plan_states, self._plan_controls = plan_states, u_plan
        self._age = 0
        self.plan = Plan(
            k=k,
            states=plan_states,
            controls=u_plan,
            references=refs,
            slacks=slacks.copy(),
            solver=self.solver,
            status=status,
            success=True,
            fallback=fallback,
            sqp_iterations=it + 1,
            qp_iterations=qp_iters,
            solve_time=solve_time,
            objective=best_obj,
            primal_residual=best.primal_residual,
            dual_residual=best.dual_residual,
            sqp_step=sqp_step,
            accurate=best.accurate,
            rescued=rescued,
        )
        return self._applied(x, self._escaped(x, u_plan, here), kappa)

    # ---------------------------------------------------------------------------------
    def escape_margin(self, x: ArrayLike, controls: ArrayLike) -> NDArray[np.float64] | float:
        """:func:`sim.escape.escape_margins` with κ_e = ``escape_backoff``.

        ``controls`` is (H, 2) or (C, H, 2) (C sequences): how far each sequence keeps the
        robot from the obstacles and walls once the noise it meets on the way is allowed for.
        """
        return escape_margins(self.scenario, x, controls, self.settings.escape.escape_backoff)

    def _escaped(
        self, x: NDArray[np.float64], controls: NDArray[np.float64], here: float
    ) -> NDArray[np.float64]:
        """The first control of ``controls``, or of an escape when the plan lingers near danger.

        ``here`` is the clearance of the robot's position.

        Only when the noise has already pushed the robot inside its first-step back-off
        m_1 (where the per-step bound no longer holds): the planned controls' first
        H = ``escape_steps`` are rolled out exactly; if the rollout comes within
        κ_e σ_p √t of an obstacle or wall at some step t (:meth:`escape_margin` < 0),
        the candidate sequence that keeps the largest such margin is taken instead, when
        it does better than the plan: a plan that stops and turns in place beside an
        obstacle, where the noise alone can push the robot in, is replaced by one that
        turns away and drives off. Recorded as the ``"escape"`` fallback. (Outside m_1 the
        check would fight the plan: with the course's noise doubled, open-loop margins
        of 3 σ √4 = 0.48 m are negative half a metre from a wall.)
        """
        H = self.settings.escape.escape_steps
        u = np.clip(controls[0], self._u_lo, self._u_hi)
        if H is None:
            return u.copy()
        if here >= self.margins[0]:
            # outside the first-step back-off the per-step bound holds: nothing to do
            return u.copy()
        seq = np.clip(controls[:H], self._u_lo, self._u_hi)
        if len(seq) < H:
            seq = np.vstack([seq, np.repeat(seq[-1:], H - len(seq), axis=0)])
        own = float(self.escape_margin(x, seq))
        if own >= 0.0:
            return u.copy()
        margins = self.escape_margin(x, self.escape_candidates)
        best = int(np.argmax(margins))
        if not margins[best] > own:
            return u.copy()
        escape = self.escape_candidates[best, 0].copy()
        planned = self.plan.controls.copy()
        planned[0] = escape
        self.plan = replace(
            self.plan,
            controls=planned,
            status=f"{self.plan.status}; escape (margin {own:.3f} -> {margins[best]:.3f} m)",
            fallback=Fallback.ESCAPE,
        )
        return escape

    def _first_step_safe(self, u: NDArray[np.float64], here: float, there: float) -> bool:
        """Whether control ``u`` keeps the noise-free next position out of the clearance floor.

        ``here`` and ``there`` are the clearances of the robot and of ``u``'s next position.

        The next position is predicted exactly; it is unsafe when it comes within
        ``margin`` (the floor that covers the solver's tolerance) of an obstacle or wall
        and closer than the robot is now. Standing still is always safe by this test, so
        a noise-free run that starts in the free space never enters an obstacle.
        """
        if not np.all(np.isfinite(u)):
            return False
        return there >= self.settings.safety.margin or there >= here

    def _applied(
        self, x: NDArray[np.float64], u: NDArray[np.float64], kappa: float
    ) -> NDArray[np.float64]:
        """The last guard, then book the step's risk and diagnostics; return ``u``.

        Whatever went before, the control returned is finite and within the limits: a
        non-finite one (which no path should produce) is replaced by standing still,
        and the plan's status says so.
        """
        if not np.all(np.isfinite(u)):
            u = np.clip(np.zeros(2), self._u_lo, self._u_hi)
            self.plan = replace(
                self.plan,
                status=f"{self.plan.status} (non-finite control replaced)",
                success=False,
                fallback=Fallback.STOP,
            )
        u = np.clip(u, self._u_lo, self._u_hi)
        risk = self.step_risk(self._next_position(x, u[0]))
        self.risk_spent += risk
        plan = self.plan
        self._info = {
            "status": plan.status,
            "fallback": "" if plan.fallback is None else plan.fallback.value,
            "rescued": plan.rescued,
            "inaccurate": not plan.accurate,
            "sqp_iterations": plan.sqp_iterations,
            "qp_iterations": plan.qp_iterations,
            "solve_time": plan.solve_time,
            "max_slack": plan.max_slack,
            "backoff": kappa,
            "risk": risk,
            "risk_spent": self.risk_spent,
        }
        return u

    # ---------------------------------------------------------------------------------
    def _fallback(
        self,
        k: int,
        x: NDArray[np.float64],
        refs: NDArray[np.float64],
        result: QPResult | None,
        qp_iters: int,
        solve_time: float,
        kappa: float,
        here: float,
    ) -> NDArray[np.float64]:
        """The previous plan shifted by one step if its next position is safe, else stop.

        ``here`` is the clearance of the robot's position.

        "Safe" means the shifted plan's next position keeps the first back-off m_1, or,
        when the robot is already closer than that, does not come closer. The stop
        turns in place towards the next reference point; when the robot is inside the
        first back-off it also drives at the speed (of a few) that leaves it furthest
        from the obstacles and walls, if that is further than standing still.
        """
        N = self.settings.cost.horizon
        sc = self.scenario
        self.fallback_count += 1
        shift = self._age + 1
        mode = Fallback.STOP
        if self._plan_controls is not None and shift < N:
            controls = self._plan_controls[shift:]  # within the limits already
            there = float(sc.clearance(self._rollout(x, controls[:1])[1, :2]))
            if there >= min(self.margins[0], here):
                mode = Fallback.SHIFTED
                controls = np.vstack([controls, np.repeat(controls[-1:], shift, axis=0)])
        if mode is Fallback.STOP:
            d = refs[0, :2] - x[:2]
            target = math.atan2(d[1], d[0]) if math.hypot(d[0], d[1]) > _NEAR_POINT else refs[0, 2]
            turn = wrap_angle(target - x[2]) / self.dt
            w = float(np.clip(turn if math.isfinite(turn) else 0.0, *sc.w_range))
            v = float(np.clip(0.0, *sc.v_range))
            if here < self.margins[0]:
                speeds = np.linspace(sc.v_range[0], sc.v_range[1], 5)
                heading = np.array([math.cos(x[2]), math.sin(x[2])])
                clear = sc.clearance(x[:2] + self.dt * speeds[:, None] * heading)
                best = int(np.argmax(clear))
                if clear[best] > float(sc.clearance(x[:2] + self.dt * v * heading)):
                    v = float(speeds[best])
            controls = np.zeros((N, 2))
            controls[:] = np.clip(0.0, *sc.v_range), 0.0
            controls[0] = v, w
            controls[1:, 1] = np.clip(0.0, *sc.w_range)
        states = self._rollout(x, controls)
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
        return self._applied(x, self._escaped(x, controls, here), kappa)


def _settings_property(group: str, name: str) -> property:
    def get(self: CEC) -> Any:
        return getattr(getattr(self.settings, group), name)

    return property(get, doc=f"``settings.{group}.{name}`` (read-only; see CECSettings).")


# The settings fields as read-only attributes (``cec.horizon``), from ``cec.settings``;
# ``solver`` and ``rescue_solver`` are the resolved backends' names, set in __init__.
for _name, _group in CECSettings.FLAT.items():
    if _name not in ("solver", "rescue_solver"):
        setattr(CEC, _name, _settings_property(_group, _name))
del _name, _group
