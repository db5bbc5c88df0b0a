"""Receding-horizon certainty-equivalent control (CEC) solved as sequential QPs.

At each step the noise is set to its mean (zero), the unicycle is linearised about a
nominal trajectory — the reference on the first step, then the previous plan shifted by
one step — and the QP of :mod:`mpc.qp` is solved; with ``sqp_iters > 1`` the model is
re-linearised about the QP's solution and solved again (sequential QPs). The first planned
control is applied.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc import sqp
from mpc.backends import Backend, available_solvers, make_backend
from mpc.field import MAX_FIELD_VALUES, PathField, field_resolution, path_field
from mpc.guard import Choice, Guard
from mpc.horizon import HorizonChoice, choose_horizon
from mpc.linearize import HULL_PAIR_REACH, closed_pairs, obstacle_pairs, scene_gaps, unwrap_headings
from mpc.plan import Fallback, Plan, Status, StepInfo
from mpc.qp import TrackingQP
from mpc.settings import CECSettings
from mpc.window import ReferenceWindow
from sim.model import euler_states
from sim.safety.backoff import first_backoff, position_std
from sim.safety.escape import escape_sequences
from sim.scenario import Scenario, course
from sim.simulate import check_state
from sim.validation import check_instance

__all__ = ["CEC"]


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

        m_t = margin + κ₁ σ_1 + κ_t · √(σ_t² − σ_1²),   t = 1 ... N,

    from the obstacles (tangent half-spaces) and the walls, σ_t the open-loop standard
    deviation of the position after t noisy steps (:func:`sim.safety.backoff.position_std`,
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
      (``step_info()["risk"]``) and the later steps pay for; its exact next position
      does not come closer than the robot is (a plan that would is slowed in the same
      way, and the escape check below keeps the rule).
    * The later steps' term κ_t · √(σ_t² − σ_1²) (κ_t = ``turn_backoff`` where the
      nominal turns in place, ``backoff`` elsewhere; :meth:`later_backoffs`) keeps room
      for where the noise may have moved the robot by then, so the plans made then can
      still meet κ₁ σ_1 (they are re-made every step; they are not the risk). It is what
      makes a plan that must stop or turn in place (the noise then random-walks it,
      uncorrected) do so further from the obstacle: its standing positions carry the
      back-off of the later steps, ``turn_backoff``'s where it turns.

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
    "shifted", "stop"; None when the main solver's solution was used). The iterations are
    :func:`mpc.sqp.run`; every fallback after them is decided, in order, by
    :meth:`mpc.guard.Guard.choose` and the guard's escape and finite checks.

    Last, the escape check (``escape_steps``, ``escape_backoff``): when the noise has
    pushed the robot inside m_1, whatever the control came from, its plan is rolled out
    exactly for a few steps, and if that leaves the robot lingering where the noise of
    those steps can push it into an obstacle, the best of a small set of escape
    sequences (turn away, drive off) is executed instead ("escape"). This is what the
    per-step bound above cannot do on its own: a plan that stops and turns in place
    spends little per step by the first-step test (standing still does not move the
    robot) while the noise random-walks it in.

    Moving obstacles (``Scenario.moving_obstacles``) are taken as known exactly (their
    paths are deterministic; no noise of their own): the half-space of a moving disc at
    predicted step t is taken against its centre at step k + t, with the same back-off
    m_t as a static disc, so the per-step bound above holds for it as stated (the next
    position is judged against the disc where it will be at k + 1). The QP has one row per
    disc per step, static or moving, on a fixed pattern; the rows' values move with the
    discs. The guard judges the measured position against the discs at k and every next
    position against them at k + 1; the escape rollout's position t against them at k + t.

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
        scenario, settings, choice = _resolved(scenario, settings, overrides)
        #: how the horizon and the gap cap were chosen (:class:`mpc.horizon.HorizonChoice`);
        #: None when both ``horizon`` and ``gap_backoff`` were set
        self.horizon_choice = choice
        self.settings = settings
        self.scenario = scenario
        solver = settings.solver
        rescue_solver = settings.rescue_solver
        cost, safety = settings.cost, settings.safety

        sc = scenario
        N = cost.horizon
        #: the steps k the controller may be called at (the reference it reads validated)
        self.window = ReferenceWindow(sc, N)
        self.dt = sc.dt
        # σ_t of the predicted positions; σ_p of one step's position noise
        self._sigma = position_std(
            N, sc.noise_std, sc.dt, max(abs(v) for v in sc.v_range), safety.backoff_steps
        )
        self._spread = np.sqrt(np.maximum(self._sigma**2 - self._sigma[0] ** 2, 0.0))
        #: below σ_p / Δ (m/s) and from ω_max / 2 (rad/s) a nominal step turns in place
        self._turn_limits = (max(sc.noise_std[:2]) / sc.dt, 0.5 * max(np.abs(sc.w_range)))
        self.margins = self.margins_for(self.first_backoff(0.0))
        #: (C, H, 2) control sequences the escape check may take instead of the plan
        escape_steps = settings.escape.escape_steps
        self.escape_candidates = (
            None if escape_steps is None else escape_sequences(sc, escape_steps)
        )
        self._qp_args = _qp_arguments(sc, settings, self.margins)
        self._leave_out_idle_gaps()
        #: the QP of the same problem without the moving discs' rows, solved at the steps
        #: whose nominal screens every moving disc out (None: no moving disc or no screen)
        self._reduced_args = _reduced_arguments(sc, self._qp_args)
        self.qp = TrackingQP(**self._qp_args)
        #: the ordered fallback chain and the safety geometry it decides by
        self.guard = Guard(
            sc,
            safety.margin,
            settings.escape.escape_steps,
            settings.escape.escape_backoff,
            self.escape_candidates,
        )
        # One period of the reference, tabulated (references are pure functions of k).
        period = sc.period
        self._ref_table = None if period is None else sc.references(np.arange(period))
        self._offsets = np.arange(1, N + 1)
        #: per step k (modulo the period), whether the guide can apply to the window
        #: k + 2 ... k + N at any back-off the run may take (None: the guide is off)
        self._guide_steps = _guide_steps(sc, settings, self.window, self._widest_margins())
        #: every disc at steps 0 ... T − 1 (T, n, 3) when some move (None when static)
        self._disc_table = None if not sc.moving_obstacles else _disc_table(sc, self.window, N)
        #: the same, each step's discs as rows (x, y, r) of (T, 3, n), for the guard
        self._disc_rows = (
            None
            if self._disc_table is None
            else np.ascontiguousarray(np.swapaxes(self._disc_table, 1, 2))
        )
        #: the shortest paths to the reference points (:mod:`mpc.field`; keeping m_1 and a
        #: share of m_2 − m_1, ``path_corridor``;
        #: None when ``path_field`` is off or discs move)
        self.paths = _path_field(sc, settings, self.margins, self.window.last_step)
        # a backend object is reset with each run's QP; a name is built afresh
        self._backend_object = solver if isinstance(solver, Backend) else None
        self.solver = solver.name if isinstance(solver, Backend) else solver
        if rescue_solver == "auto":
            auto = self.solver == "osqp" and "daqp" in available_solvers()
            rescue_solver = "daqp" if auto else None
        self.rescue_solver = rescue_solver
        self.reset()

    def _leave_out_idle_gaps(self) -> None:
        """Turn the hull and the gap cap off in the QP's arguments where no gap of the
        scene can close at the largest m_1 (hull) or the widest m_t (cap) a run can take:
        the same runs, cheaper."""
        sc, args = self.scenario, self._qp_args
        largest = self._widest_margins()
        if args["gap_hull"]:
            pairs = obstacle_pairs(sc.obstacles, HULL_PAIR_REACH * largest[0])
            args["gap_hull"] = bool(closed_pairs(pairs, largest[0]).any())
        if args["gap_backoff"]:
            width = scene_gaps(sc.obstacles, sc.bounds).width
            args["gap_backoff"] = bool(((width > 0.0) & (width < 2.0 * largest.max())).any())

    @property
    def caps_gaps(self) -> bool:
        """Whether the gap cap (``gap_backoff``) acts in this controller's QPs: it is on,
        the discs are static, and the scene has a gap it can cap at the widest back-off a
        run can take (else the runs are those without it)."""
        return bool(self._qp_args["gap_backoff"])

    @property
    def last_step(self) -> int | None:
        """The last step k the controller can be called at (its horizon reads the
        reference validated up to there); None for a periodic reference (any k)."""
        return self.window.last_step

    # ---------------------------------------------------------------------------------
    def identity(self) -> dict[str, Any]:
        """What identifies this controller's behaviour, for certification records.

        Every settings field flat (:meth:`CECSettings.as_dict`), with ``solver`` and
        ``rescue_solver`` resolved to the backends' names, the time step ``dt``, the
        start-of-run back-offs ``margins``, the ``escape_candidates`` and the fresh
        controller's ``plan`` (None), ``fallback_count`` (0) and ``risk_spent`` (0.0)
        (the ``horizon`` run, chosen or set, without ``horizon_candidates``;
        ``halfspace_guide`` and ``guide_reach`` only when the guide is on, ``gap_hull``
        and ``gap_backoff`` only when on, ``turn_backoff`` only when set, the ``path_*``
        fields only with the path field, ``moving_screen`` only with moving obstacles):
        the same keys and values :func:`sim.certify.controller_settings` read from the
        CEC's attributes before the settings were grouped, so a certification recorded
        then resumes. Depends on the settings and the scenario only, not on the runs.
        """
        out = {k: v for k, v in self.settings.as_dict().items() if k not in ("solver",)}
        # the horizon runs as chosen (``horizon``); the candidates only chose it
        del out["horizon_candidates"]
        if not self.settings.sqp.halfspace_guide:
            # off, they change nothing: a certification recorded before they existed resumes
            del out["halfspace_guide"], out["guide_reach"]
        if not self.settings.sqp.gap_hull:
            del out["gap_hull"]
        if not self.settings.sqp.gap_backoff:
            del out["gap_backoff"]
        if self.settings.safety.turn_backoff is None:
            del out["turn_backoff"]  # (``backoff`` everywhere, as before it existed)
        if not self.settings.sqp.path_field:
            del out["path_field"], out["path_detour"], out["path_resolution"]
            del out["path_corridor"]
        if not self.scenario.moving_obstacles:
            del out["moving_screen"]  # it changes nothing without moving obstacles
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
        self._full = self._solvers(self._qp_args)
        self._reduced = None
        if self._reduced_args is not None and self._backend_object is None:
            self._reduced = self._solvers(self._reduced_args)
            self._kept_rows = _kept_rows(self._full[0], self._reduced[0])
        self.qp, self.backend, self.rescue = self._full
        self.plan: Plan | None = None
        # the last accepted QP solution, primal and dual (warm starts of the next step)
        self._primal: NDArray[np.float64] | None = None
        self._dual: NDArray[np.float64] | None = None
        self._plan_controls: NDArray[np.float64] | None = None
        self._age = 0  # calls since the last accepted plan was made, minus one
        self.fallback_count = 0
        self.risk_spent = 0.0
        self._info: dict[str, bool | int | float | str] = {}  # a StepInfo after a call

    def _solvers(self, qp_args: dict[str, Any]) -> tuple[TrackingQP, Backend, Backend | None]:
        """A QP of ``qp_args`` with its main and rescue backends, set up afresh."""
        qp = TrackingQP(**qp_args)
        if self._backend_object is not None:
            backend = self._backend_object
            backend.reset(qp)
        else:
            backend = make_backend(self.solver, qp, self.settings.sqp.solver_options)
        rescue = None if self.rescue_solver is None else make_backend(self.rescue_solver, qp)
        return qp, backend, rescue

    # ---------------------------------------------------------------------------------
    def first_backoff(self, spent: float) -> float:
        """κ₁, the next step's back-off in standard deviations, after ``spent`` risk.

        :func:`sim.safety.backoff.first_backoff` with this controller's ``risk``,
        ``risk_steps``, ``max_backoff`` and ``backoff``.
        """
        s = self.settings.safety
        return first_backoff(s.risk, s.risk_steps, s.max_backoff, s.backoff, spent=spent)

    def margins_for(
        self, first_backoff: float, later: float | NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """The back-off m_t, t = 1 ... N, for a next-step back-off of κ₁ deviations.

        ``m_t = margin + κ₁ σ_1 + κ_t · √(σ_t² − σ_1²)``
        (:func:`sim.safety.backoff.noise_margins`), κ_t = ``later`` (a number or one per
        step; default ``backoff``).
        """
        s = self.settings.safety
        kappa = s.backoff if later is None else later
        return s.margin + first_backoff * self._sigma[0] + kappa * self._spread

    def later_backoffs(self, controls: NDArray[np.float64]) -> NDArray[np.float64] | float:
        """κ_t of the later steps for the nominal ``controls`` (N, 2): ``turn_backoff``
        at each step t whose control t − 1 turns in place (speed below σ_p / Δ, turn rate
        at half ω_max or more), ``backoff`` elsewhere; ``backoff`` alone without a
        ``turn_backoff``."""
        s = self.settings.safety
        if s.turn_backoff is None:
            return s.backoff
        speed, rate = self._turn_limits
        turning = (np.abs(controls[:, 0]) < speed) & (np.abs(controls[:, 1]) >= rate)
        return np.where(turning, s.turn_backoff, s.backoff)

    def _widest_margins(self) -> NDArray[np.float64]:
        """m_t at the largest κ₁ and the larger of ``backoff`` and ``turn_backoff``: the
        widest back-offs a run can take."""
        s = self.settings.safety
        later = max(s.backoff, s.turn_backoff if s.turn_backoff is not None else s.backoff)
        return self.margins_for(_largest_backoff(self.settings), later)

    def step_risk(self, position: ArrayLike) -> float:
        """Bound on the probability that one step's noise puts ``position`` in collision.

        Σ over obstacles and walls of Φ(−d / σ_p), d the distance to each (negative
        inside), σ_p the position noise's largest standard deviation: for each obstacle
        the noise must cross the tangent line at the nearest point, a half-plane that
        holds the disc. Without noise, the number of obstacles and walls at d <= 0.
        """
        return self.guard.step_risk(position)

    def escape_margin(self, x: ArrayLike, controls: ArrayLike) -> NDArray[np.float64] | float:
        """:func:`sim.safety.escape.escape_margins` with κ_e = ``escape_backoff``.

        ``controls`` is (H, 2) or (C, H, 2) (C sequences): how far each sequence keeps the
        robot from the obstacles and walls once the noise it meets on the way is allowed for.
        """
        return self.guard.escape_margin(x, controls)

    def step_info(self) -> StepInfo:
        """Diagnostics of the last call, the same keys at every call (:class:`mpc.StepInfo`)."""
        return StepInfo(**self._info)

    def references(self, k: int) -> NDArray[np.float64]:
        """r_{k+1} ... r_{k+N}, shape (N, 3), headings as the reference gives them."""
        idx = k + self._offsets
        if self._ref_table is not None:
            return self._ref_table[idx % len(self._ref_table)]
        return self.scenario.references(idx)

    def obstacles_at(self, k: int) -> NDArray[np.float64]:
        """Every disc (static, then moving) at steps k ... k + N, shape (N + 1, n, 3)."""
        return self._discs_from(self.window.check_step(k))

    def _discs_from(self, k: int) -> NDArray[np.float64]:
        table = self._disc_table
        N = self.settings.cost.horizon
        if table is not None and k + N < len(table):
            return table[k : k + N + 1]
        return self.scenario.obstacles_at(k + np.arange(N + 1))

    def _nominal_from_reference(
        self, x: NDArray[np.float64], refs: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """States [x, r_1 ... r_N] and the reference's feed-forward controls."""
        dt = self.dt
        states = np.vstack([x, refs])
        d = np.diff(states, axis=0)
        v = np.hypot(d[:, 0], d[:, 1]) / dt
        w = d[:, 2] / dt
        controls = np.clip(np.stack([v, w], axis=1), self.guard.u_lo, self.guard.u_hi)
        return states, controls

    def _shifted(
        self, shift: int, x: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The last plan's controls moved ``shift`` steps forward, rolled out from ``x``.

        Returns nominal states (N + 1, 3), controls (N, 2), and the primal and dual
        warm starts (the old solution shifted, its states replaced by the rollout).
        """
        qp = self._full[0]  # (the warm starts are kept in its layout)
        primal, dual = qp.shift_indices(shift)
        z = self._primal[primal]
        y = self._dual[dual] if self._dual is not None else np.zeros(qp.layout.n_rows)
        u, xs, _ = qp.unpack(z)
        # The nominal is the shifted controls rolled out from the measured state: a
        # trajectory of the model itself, starting where the robot actually is, so the
        # first predicted position and its obstacle half-space are exact for the nominal
        # control.
        states = euler_states(x, u, self.dt)
        xs[:] = states[1:]
        return states, u.copy(), z, y

    # ---------------------------------------------------------------------------------
    def __call__(self, k: int, x: ArrayLike) -> NDArray[np.float64]:
        """The control (v, omega) for state ``x`` at step ``k``, shape (2,).

        The step: the nominal (the last plan shifted, or the reference), the SQP
        iterations (:func:`mpc.sqp.run`), then the guard's ordered fallback chain
        (:meth:`mpc.guard.Guard.choose`, the escape check, the last finite check).
        """
        x = check_state(x)
        k = self.window.check_step(k)
        N = self.settings.cost.horizon
        qp, guard = self._full[0], self.guard
        refs = self.references(k).copy()
        refs[:, 2] = unwrap_headings(x[2], refs[:, 2])
        kappa = self.first_backoff(self.risk_spent)
        if self._disc_table is not None:  # the discs at k ... k + N
            discs = self._discs_from(k)
            rows = self._disc_rows
            tabulated = k + N < len(rows)
            guard.set_step(k, rows[k : k + 2] if tabulated else None, discs[1:])
            qp.set_obstacles(discs[1:])
        if self._guide_steps is not None:  # (k <= the window's last step)
            qp.guide_applies = bool(self._guide_steps[k % len(self._guide_steps)])
        here = guard.here_clearance(float(x[0]), float(x[1]))  # of the measured position

        shift = self._age + 1
        if self._primal is None or shift >= N:
            states, controls = self._nominal_from_reference(x, refs)
            z0 = qp.pack(controls, states[1:])
            y0 = np.zeros(qp.layout.n_rows)
        else:
            states, controls, z0, y0 = self._shifted(shift, x)
        self.margins = self.margins_for(kappa, self.later_backoffs(controls))
        guard.first_margin = self.margins[0]
        guard.second_margin = self.margins[1] if N > 1 else math.inf
        if self._reduced is not None:
            y0 = self._choose_qp(x, states, discs, y0)
        qp = self.qp
        qp.set_margins(self.margins)
        if self.paths is not None:
            qp.position_targets = partial(
                self.paths.targets, k, detour=self.settings.sqp.path_detour
            )
        outcome = sqp.run(
            qp,
            self.backend,
            self.settings.sqp,
            x,
            refs,
            (states, controls),
            (z0, y0),
            lambda speed: guard.keeps_first_step(x, speed),
        )
        rescue = None
        if self.rescue is not None:
            # the same QP (still at the first iteration's linearisation), another solver
            warm = z0 if outcome.iterations == 1 else None
            rescue = partial(sqp.solve_contained, self.rescue, qp, warm, None)
        choice = guard.choose(
            x,
            here,
            outcome.best,
            outcome.last,
            lambda result: qp.unpack(result.primal)[0],
            rescue,
            self._plan_controls,
            shift,
            refs,
        )
        return self._finish(x, self._plan(k, x, refs, outcome, choice), here, kappa)

    def _choose_qp(
        self,
        x: NDArray[np.float64],
        states: NDArray[np.float64],
        discs: NDArray[np.float64],
        y0: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """The step's QP (``self.qp``, its backends): the one without the moving discs'
        rows when the nominal ``states`` screen every moving disc out
        (:meth:`mpc.qp.TrackingQP.screen`), else the full one; returns the dual warm
        start ``y0`` (the full QP's rows) in the chosen QP's rows."""
        full, reduced = self._full[0], self._reduced[0]
        screened = full.screen(x, states[1:, :2], self.margins)
        if len(screened) < full.n_obstacles - full.n_static:
            self.qp, self.backend, self.rescue = self._full
            full.reuse_screen(screened)  # its first update is about these states
            return y0
        self.qp, self.backend, self.rescue = self._reduced
        reduced.set_obstacles(discs[1:, : full.n_static])
        return y0[self._kept_rows]

    def _plan(
        self,
        k: int,
        x: NDArray[np.float64],
        refs: NDArray[np.float64],
        outcome: sqp.SQPOutcome,
        choice: Choice,
    ) -> Plan:
        """The step's plan: the fields every plan has, with those of the QP solution the
        guard chose (:meth:`_qp_fields`) or of its fallback (:meth:`_fallback_fields`)."""
        if choice.result is None:
            own = self._fallback_fields(x, choice)
        else:
            own = self._qp_fields(x, outcome, choice)
        return Plan(
            k=k,
            references=refs,
            solver=self.solver,
            fallback=choice.fallback,
            qp_iterations=outcome.qp_iterations,
            solve_time=outcome.solve_time + choice.solve_time,
            **own,
        )

    def _qp_fields(
        self, x: NDArray[np.float64], outcome: sqp.SQPOutcome, choice: Choice
    ) -> dict[str, Any]:
        """The plan's own fields for a QP solution (the main solver's or the rescue's);
        keeps it for the next step's warm start."""
        best, last = choice.result, choice.last
        qp = self.qp
        if choice.rescued:  # the main solver's failure, then the rescue's status
            status = Status(best.status, failed=last.status, rescue_solver=self.rescue_solver)
            objective, sqp_step = qp.objective(best.primal), float("nan")
        else:
            if last is not best:  # a later SQP iteration failed: the earlier one is used
                status = Status(best.status, last.status, failed_iteration=outcome.iterations)
            else:
                status = Status(best.status)
            objective, sqp_step = outcome.objective, outcome.sqp_step
        u_plan, x_plan, slacks = qp.unpack(best.primal)
        u_plan = self.guard.within_limits(u_plan)
        if choice.speed is not None:
            # The QP paid the first step's slack to enter the back-off (a large tracking
            # error can outbid its penalty): the executed step keeps it, turning as planned.
            status = replace(status, slowed=(float(u_plan[0, 0]), choice.speed))
            u_plan[0, 0] = choice.speed
        plan_states = np.vstack([x, x_plan])
        self._primal, self._dual = best.primal, best.dual
        if qp is not self._full[0] and best.dual is not None:  # kept in the full QP's rows
            self._dual = np.zeros(self._full[0].layout.n_rows)
            self._dual[self._kept_rows] = best.dual
        self._plan_controls = u_plan
        self._age = 0
        return dict(
            states=plan_states,
            controls=u_plan,
            slacks=slacks.copy(),
            status=status,
            success=True,
            sqp_iterations=outcome.iterations,
            objective=objective,
            primal_residual=best.primal_residual,
            dual_residual=best.dual_residual,
            sqp_step=sqp_step,
            accurate=best.accurate,
            rescued=choice.rescued,
        )

    def _fallback_fields(self, x: NDArray[np.float64], choice: Choice) -> dict[str, Any]:
        """The plan's own fields for a shifted or stop fallback (steps 4-5 of the guard)."""
        N = self.settings.cost.horizon
        self.fallback_count += 1
        states = euler_states(x, choice.controls, self.dt)
        self._age += 1
        result = choice.last
        return dict(
            states=states,
            controls=choice.controls,
            slacks=np.zeros(N),
            status=Status(
                result.status if result is not None else "not solved",
                first_step_unsafe=choice.first_step_unsafe,
            ),
            success=False,
            sqp_iterations=1,
            objective=float("nan"),
            primal_residual=float("nan") if result is None else result.primal_residual,
            dual_residual=float("nan") if result is None else result.dual_residual,
        )

    def _finish(
        self, x: NDArray[np.float64], plan: Plan, here: float, kappa: float
    ) -> NDArray[np.float64]:
        """Steps 6-7 of the guard (escape, finite), then book the step's risk and info."""
        guard = self.guard
        u = guard.within_limits(plan.controls[0])
        escape = guard.escape(x, plan.controls, here)
        if escape is not None:
            planned = plan.controls.copy()
            planned[0] = escape.control
            plan = replace(
                plan,
                controls=planned,
                status=replace(plan.status, escape=(escape.own, escape.margin)),
                fallback=Fallback.ESCAPE,
            )
            u = escape.control
        still = guard.finite(u)
        if still is not None:
            u = still
            plan = replace(
                plan,
                status=replace(plan.status, non_finite=True),
                success=False,
                fallback=Fallback.STOP,
            )
        self.plan = plan
        u = guard.within_limits(u)
        risk = guard.step_risk(guard.next_position(x, u[0]))
        self.risk_spent += risk
        self._info = {
            "status": str(plan.status),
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


def _resolved(
    scenario: Scenario | None, settings: CECSettings | None, overrides: dict[str, Any]
) -> tuple[Scenario, CECSettings, HorizonChoice | None]:
    """The CEC's scenario (the course by default) and settings (the defaults, with the
    ``overrides``), checked, with the horizon and the gap cap chosen for the scenario
    where they are None (:func:`mpc.horizon.choose_horizon`; the choice, else None: both
    set)."""
    if scenario is None:
        scenario = course()
    check_instance("scenario", scenario, Scenario, "a sim.Scenario")
    if settings is None:
        settings = CECSettings()
    elif not isinstance(settings, CECSettings):
        raise TypeError(f"settings must be an mpc.CECSettings, got {settings!r}")
    if overrides:
        settings = settings.replace(**overrides)
    if settings.cost.horizon is not None and settings.sqp.gap_backoff is not None:
        return scenario, settings, None
    choice = choose_horizon(scenario, settings, lambda s: CEC(scenario, s))
    chosen = settings.replace(horizon=choice.horizon, gap_backoff=choice.gap_backoff)
    return scenario, chosen, choice


def _disc_table(scenario: Scenario, window: ReferenceWindow, horizon: int) -> NDArray[np.float64]:
    """Every disc at the steps a run reads, 0 ... last + N (checked finite, for a horizon
    longer than the scenario validated)."""
    last = window.last_step if window.last_step is not None else scenario.steps - 1
    table = scenario.obstacles_at(np.arange(last + horizon + 1))
    bad = np.flatnonzero(~np.all(np.isfinite(table), axis=(1, 2)))
    if bad.size:
        raise ValueError(
            f"the moving obstacles of scenario {scenario.name!r} must be finite at every step "
            f"a horizon of {horizon} reads, got {table[bad[0]].tolist()} at step k={bad[0]}"
        )
    return table


def _qp_arguments(
    scenario: Scenario, settings: CECSettings, margins: NDArray[np.float64]
) -> dict[str, Any]:
    """The keywords of :class:`mpc.qp.TrackingQP` for ``scenario`` and ``settings``."""
    sc, cost, slacks = scenario, settings.cost, settings.slacks
    return dict(
        horizon=cost.horizon,
        dt=sc.dt,
        obstacles=sc.obstacles_at(0) if sc.moving_obstacles else sc.obstacles,
        bounds=sc.bounds,
        v_range=sc.v_range,
        w_range=sc.w_range,
        Q=cost.Q,
        q_heading=cost.q,
        R=cost.R,
        gamma=cost.gamma,
        terminal=cost.terminal,
        margins=margins,
        slack_penalty=slacks.slack_penalty,
        slack_quadratic=slacks.slack_quadratic,
        linearization_speed=settings.sqp.linearization_speed,
        first_step_penalty=slacks.first_step_penalty,
        halfspace_guide=settings.sqp.halfspace_guide,
        guide_reach=settings.sqp.guide_reach,
        gap_hull=settings.sqp.gap_hull,
        gap_backoff=settings.sqp.gap_backoff and not sc.moving_obstacles,
        n_static=len(sc.obstacles),
        screen_distance=_screen_distance(sc, settings.sqp.moving_screen),
    )


def _path_field(
    scenario: Scenario,
    settings: CECSettings,
    margins: NDArray[np.float64],
    last_step: int | None,
) -> PathField | None:
    """The shortest paths to the reference points of ``scenario`` that keep
    m_1 + ``path_corridor`` (m_2 − m_1) of the start-of-run ``margins``
    (:func:`mpc.field.path_field`), for steps 1 ... N of every step a run can ask for
    (up to ``last_step``, the window's: the references past it are not validated);
    None when ``path_field`` is off or discs move. On cells coarser than
    ``path_resolution`` (a warning) where its grid would hold more than
    :data:`mpc.field.MAX_FIELD_VALUES` distances; none (a warning) where even 2 x 2 would."""
    if not settings.sqp.path_field or scenario.moving_obstacles:
        return None
    period, horizon = scenario.period, settings.cost.horizon
    points = period if period is not None else scenario.steps + horizon + 1
    if period is None and last_step is not None:
        points = min(points, last_step + horizon + 1)
    asked = settings.sqp.path_resolution
    resolution = field_resolution(scenario, points, asked)
    if resolution != asked:
        then = "no path field" if resolution is None else f"cells of {resolution:.4g} m"
        warnings.warn(
            f"path_resolution {asked} m would give a path field of more than "
            f"MAX_FIELD_VALUES = {MAX_FIELD_VALUES:,} distances for this scenario "
            f"({points} reference points): {then}",
            UserWarning,
            stacklevel=4,
        )
        if resolution is None:
            return None
    first = float(margins[0])
    second = float(margins[1]) if len(margins) > 1 else first
    clearance = first + settings.sqp.path_corridor * (second - first)
    return path_field(scenario, clearance, resolution, points)


def _reduced_arguments(scenario: Scenario, qp_args: dict[str, Any]) -> dict[str, Any] | None:
    """The keywords of the QP without the moving discs' rows (the static discs still
    given per step, so that it is the full QP's problem with those rows left out), or
    None when there is no moving disc or no screening."""
    if not scenario.moving_obstacles or qp_args["screen_distance"] is None:
        return None
    n_static = len(scenario.obstacles)
    return dict(
        qp_args,
        obstacles=qp_args["obstacles"][:n_static],
        n_static=n_static,
        screen_distance=None,
    )


def _kept_rows(full: TrackingQP, reduced: TrackingQP) -> NDArray[np.intp]:
    """The rows of ``full`` that ``reduced`` has, in its order: every block but the
    moving discs' obstacle rows (the obstacle rows are step-major, static discs first)."""
    keep = np.ones(full.layout.n_rows, dtype=bool)
    keep[full.layout.rows.obstacles.indices()[:, full.n_static :].ravel()] = False
    kept = np.flatnonzero(keep)
    if len(kept) != reduced.layout.n_rows:  # the two layouts must agree
        raise RuntimeError("the reduced QP's rows are not the full QP's without the moving discs")
    return kept


def _largest_backoff(settings: CECSettings) -> float:
    """The largest κ₁ a run can take: ``max_backoff`` with a risk budget (or ``backoff``
    if larger), ``backoff`` without."""
    safety = settings.safety
    return safety.backoff if safety.risk is None else max(safety.max_backoff, safety.backoff)


def _guide_steps(
    scenario: Scenario,
    settings: CECSettings,
    window: ReferenceWindow,
    bound: NDArray[np.float64],
) -> NDArray[np.bool_] | None:
    """Whether :func:`mpc.linearize.guided_normals` can change a normal at step k: some
    reference r_{k+t}, t = 2 ... N, within the back-off disc of a static obstacle, for a
    back-off at most ``bound`` (N,), the widest the run can take (κ₁ at ``max_backoff``,
    or ``backoff`` without a risk budget, and the larger later κ; with a relative slack,
    so rounding cannot hide one). One entry
    per step of a period, or of the validated window; None when the guide is off or does
    not apply (moving obstacles, no obstacle). Where it is False the guide is skipped:
    it would return the nominal's normals unchanged."""
    if not settings.sqp.halfspace_guide or scenario.moving_obstacles or not len(scenario.obstacles):
        return None
    # bound (N,): m_t at the largest κ₁ and later κ (CEC._widest_margins)
    N = len(bound)
    count = scenario.period if scenario.period is not None else window.last_step + 1
    points = scenario.period if scenario.period is not None else count + N
    # per reference point, its distance to the nearest disc's edge, in chunks (a long
    # reference with many discs must not make a (points, n) array at once)
    obstacles = scenario.obstacles
    edge = np.empty(points)
    for start in range(0, points, _CHUNK):
        refs = scenario.references(np.arange(start, min(start + _CHUNK, points)))[:, :2]
        e = refs[:, None, :] - obstacles[None, :, :2]
        edge[start : start + len(refs)] = (np.hypot(e[..., 0], e[..., 1]) - obstacles[:, 2]).min(1)
    idx = np.arange(count)[:, None] + np.arange(2, N + 1)[None, :]  # r_{k+2} ... r_{k+N}
    if scenario.period is not None:
        idx %= scenario.period
    # inside a back-off disc: |r − c| < r_j + m_t; 1 nm of slack so rounding cannot hide one
    return (edge[idx] < bound[1:] + 1e-9).any(axis=1)


#: Reference points per chunk of :func:`_guide_steps`.
_CHUNK = 65536


def _screen_distance(scenario: Scenario, steps: float | None) -> float | None:
    """``moving_screen`` in metres: that many steps at the scenario's fastest speed."""
    if steps is None or not scenario.moving_obstacles:
        return None
    fastest = max(abs(scenario.v_range[0]), abs(scenario.v_range[1]))
    return steps * fastest * scenario.dt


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
