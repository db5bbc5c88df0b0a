"""The settings of :class:`mpc.CEC` as one frozen, validated object."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from mpc.backends import Backend, available_solvers, check_solver_options
from mpc.exceptions import SolverNotFound
from sim import escape
from sim.validation import check_int, check_number, check_weight_matrix

__all__ = ["CECSettings"]


@dataclass(frozen=True, eq=False)
class CECSettings:
    """Everything :class:`mpc.CEC` is configured by, except the scenario; validated once.

    ``mpc.CEC(scenario, settings=s)``, ``mpc.CEC(scenario, horizon=12)`` and
    ``mpc.CEC(scenario, settings=s, horizon=12)`` (keywords override ``s``) are the same
    object model; :meth:`replace` makes a validated variant.

    Attributes
    ----------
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
    iteration_budget : int or None
        Solver iterations per step, shared by its QPs, >= 1. Default 250: the first QP
        may use the solver's own cap (OSQP's ``max_iter``, 200), a second one what the
        first left, and none is started with fewer than 25 left. None: each QP has the
        solver's cap (set it so, or higher, when raising ``max_iter`` in
        ``solver_options`` for tight solves). It bounds the step's time (OSQP: about
        2 µs an iteration here) where two QPs that both stopped at the cap made the
        slowest 1 % of the steps.
    sqp_tol : float
        Re-linearise while the QP's predicted states differ from the nominal by more
        than this (max norm over positions in metres and headings in radians), >= 0.
        Default 0.2.
    margin : float
        Clearance floor in metres added to every back-off, >= 0. Default 0.002: five
        times the largest constraint violation OSQP's tolerance (``eps_abs`` =
        ``eps_rel`` = 1e-4) allows here (3e-4 m seen), so that without noise the robot
        never touches an obstacle when a safe path exists.
    backoff : float
        κ, deviations of the later steps' spread √(σ_t² − σ_1²), >= 0. Default 2.5,
        chosen for safety over tracking: where the course's reference turns round C2
        faster than ω_max allows, the plan stops and turns in place for 3-4 steps, and
        with 1.5 it stopped 0.30 m from C2, where two 2.5-3 σ pushes while it turned
        hit it (1 run in 1000, seeds 40000-40999, error_trans 23.0); with 2.5 it stops
        about 0.40 m away (0 in 1000, 0.1 % quantile of min clearance 0.053 m,
        error_trans 24.6).
    backoff_steps : int or None
        σ_t grows over this many steps and then stays (None: over the whole horizon).
        Default 6, about the time to turn round in place (π at ω_max).
    risk : float or None
        Δ, the budget of collision probability per run, in (0, 1). Default 1e-5. None:
        a fixed next-step back-off κ₁ = ``backoff`` instead of the budget.
    risk_steps : int
        H >= 1: step k may spend 1/H of what is left of the budget. Default 20, so the
        first step near an obstacle keeps κ₁ = Φ⁻¹(1 − 5e-7) = 4.9 standard deviations.
    max_backoff : float
        Cap of κ₁, >= 0 (a spent budget would make it infinite). Default 6.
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
    solver : str or mpc.backends.Backend
        ``"osqp"`` (fast path), ``"cvxpy"``, or any installed qpsolvers name; see
        :func:`mpc.available_solvers`. Or a backend object (its ``reset(qp)`` is called
        with the controller's QP before every run).
    linearization_speed : float
        The heading's effect on the predicted positions is linearised at a speed of at
        least this (m/s), >= 0. Default 0.1. At a nominal speed of 0 the linearised
        position does not depend on the heading, so a plan that has stopped in front of
        an obstacle centred on its path cannot see that turning and then driving gets
        it round, and deadlocks. The first predicted step is exact whatever this is.
    solver_options : dict, optional
        Backend settings (OSQP settings, qpsolvers keyword arguments, or cvxpy's
        ``solver=`` and solve options).
    accept_inaccurate : bool
        Use a solution the solver reports as inaccurate (OSQP's "solved inaccurate": it
        stopped at its iteration cap with the residuals within 10 times its tolerances)
        when the first step it plans, the only one executed before the next solve, keeps
        the first back-off m_1, less ``margin``, exactly (the next position is predicted
        exactly). Default True. Such a QP (about 9 % on the course: a plan sliding along
        the back-off of an obstacle, where ADMM needs 300-3,000 iterations to settle the
        active set) is then not handed to ``rescue_solver``; its later, re-planned steps
        may miss their back-offs by a few millimetres. False, or a first step inside
        m_1: it is rescued.
    rescue_solver : str or None
        Backend that re-solves a QP the main solver failed on, before the plan
        fallbacks; "auto" (default) is DAQP (an exact active-set solver, 0.15-0.3 ms here)
        with the OSQP fast path when installed, None disables it.

    escape_steps : int or None
        H >= 1, steps of the escape check. Default 4. When the noise has pushed the robot
        inside its first-step back-off m_1, the first H controls about to be executed
        (the plan's, or a fallback's) are rolled out exactly; if the rollout comes within
        κ_e σ_p √t of an obstacle or wall at a step t (σ_p one step's position noise),
        the sequence of a small set (:func:`sim.escape.escape_sequences`: constant
        controls on a 5 × 5 lattice of the limits; turn in place for j steps, then drive
        straight) that keeps the largest such margin is executed instead, when it does
        better: the plan that has stopped and turns in place beside an obstacle, where
        the noise alone pushes the robot in, turns away and drives off. None disables
        it. With it, lemniscate seed 263 (a plan turning back towards the centre
        obstacle for four steps at 0.26-0.06 m) keeps 0.087 m. Checked only inside m_1:
        everywhere, it fought the plan with the course's noise doubled (open-loop
        margins 3 σ √4 = 0.48 m are negative half a metre from a wall; one run of 2,000
        dithered in a corner and came within 7 mm of it).
    escape_backoff : float
        κ_e >= 0, deviations of the escape check's margin. Default 3.

    Raises
    ------
    ValueError
        Naming the parameter and the value, for any invalid one.
    """

    horizon: int = 9
    Q: Any = (1.0, 1.0)
    q: float = 0.01
    R: Any = (0.01, 0.003)
    gamma: float = 0.9
    terminal: float = 20.0
    sqp_iters: int = 2
    sqp_tol: float = 0.2
    iteration_budget: int | None = 250
    margin: float = 0.002
    backoff: float = 2.5
    backoff_steps: int | None = 6
    risk: float | None = 1e-5
    risk_steps: int = 20
    max_backoff: float = 6.0
    slack_penalty: float = 20.0
    slack_quadratic: float = 1000.0
    linearization_speed: float = 0.1
    first_step_penalty: float = 10.0
    solver: str | Backend = "osqp"
    solver_options: dict[str, Any] | None = field(default=None)
    accept_inaccurate: bool = True
    rescue_solver: str | None = "auto"
    escape_steps: int | None = escape.DEFAULT_STEPS
    escape_backoff: float = escape.DEFAULT_BACKOFF

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "horizon", check_int("horizon", self.horizon, 1))
        put(self, "Q", check_weight_matrix("Q", self.Q))
        put(self, "R", check_weight_matrix("R", self.R))
        put(self, "q", check_number("q", self.q, 0.0))
        put(self, "gamma", check_number("gamma", self.gamma, 0.0, 1.0, low_open=True))
        put(self, "terminal", check_number("terminal", self.terminal, 0.0))
        put(self, "sqp_iters", check_int("sqp_iters", self.sqp_iters, 1))
        put(self, "sqp_tol", check_number("sqp_tol", self.sqp_tol, 0.0))
        if self.iteration_budget is not None:
            put(self, "iteration_budget", check_int("iteration_budget", self.iteration_budget, 1))
        put(self, "margin", check_number("margin", self.margin, 0.0))
        put(self, "backoff", check_number("backoff", self.backoff, 0.0))
        if self.backoff_steps is not None:
            put(self, "backoff_steps", check_int("backoff_steps", self.backoff_steps, 1))
        if self.risk is not None:
            risk = check_number("risk", self.risk, 0.0, 1.0, low_open=True, high_open=True)
            put(self, "risk", risk)
        put(self, "risk_steps", check_int("risk_steps", self.risk_steps, 1))
        put(self, "max_backoff", check_number("max_backoff", self.max_backoff, 0.0))
        if self.escape_steps is not None:
            put(self, "escape_steps", check_int("escape_steps", self.escape_steps, 1))
        put(self, "escape_backoff", check_number("escape_backoff", self.escape_backoff, 0.0))
        put(
            self,
            "slack_penalty",
            check_number("slack_penalty", self.slack_penalty, 0.0, low_open=True),
        )
        put(self, "slack_quadratic", check_number("slack_quadratic", self.slack_quadratic, 0.0))
        put(
            self,
            "linearization_speed",
            check_number("linearization_speed", self.linearization_speed, 0.0),
        )
        put(
            self,
            "first_step_penalty",
            check_number("first_step_penalty", self.first_step_penalty, 0.0, low_open=True),
        )
        if not isinstance(self.solver, (str, Backend)):
            raise TypeError(
                f"solver must be a backend name (str) or an mpc.backends.Backend, "
                f"got {self.solver!r}"
            )
        if isinstance(self.solver, str):
            if self.solver not in available_solvers():
                raise SolverNotFound(self.solver, available_solvers())
            put(self, "solver_options", check_solver_options(self.solver, self.solver_options))
        elif self.solver_options is not None:
            raise ValueError(
                f"solver_options are for a backend given by name; a backend object "
                f"({self.solver!r}) is configured when it is built, got {self.solver_options!r}"
            )
        if not isinstance(self.accept_inaccurate, (bool, np.bool_)):
            raise TypeError(
                f"accept_inaccurate must be True or False, got {self.accept_inaccurate!r}"
            )
        put(self, "accept_inaccurate", bool(self.accept_inaccurate))
        if self.rescue_solver is not None and not isinstance(self.rescue_solver, str):
            raise TypeError(
                f"rescue_solver must be a backend name, 'auto' or None, got {self.rescue_solver!r}"
            )
        if self.rescue_solver not in (None, "auto") and self.rescue_solver not in (
            available_solvers()
        ):
            raise SolverNotFound(self.rescue_solver, available_solvers(), "rescue_solver")

    def replace(self, **changes: Any) -> CECSettings:
        """A validated copy with ``changes``; unknown names are a TypeError naming them."""
        unknown = sorted(set(changes) - {f.name for f in fields(self)})
        if unknown:
            raise TypeError(
                f"unknown CEC settings {unknown}; known: {sorted(f.name for f in fields(self))}"
            )
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return CECSettings(**values)
