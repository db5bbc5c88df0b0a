"""The result of one control call: the predicted trajectory and how it was obtained."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import TypedDict

import numpy as np
from numpy.typing import NDArray

from sim.safety.fallback import Fallback

__all__ = ["Event", "Plan", "Status", "StepInfo"]


class Event(str, Enum):
    """Something that happened at a step beyond the QP's own status (:attr:`Status.events`)."""

    RESCUED = "rescued"  #: the main solver failed; the rescue solver's solution is used
    SQP_FAILED = "sqp failed"  #: a later SQP iteration failed; the earlier solution is used
    FIRST_STEP_UNSAFE = "first step unsafe"  #: the solution's first step was dropped
    SLOWED = "slowed"  #: the first step's speed was cut to keep m_1
    ESCAPE = "escape"  #: an escape sequence replaced the controls
    NON_FINITE = "non-finite control replaced"  #: the last guard stood still

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True, eq=False)
class Status:
    """How a plan was obtained, as fields; ``str(status)`` is the one-line report.

    Attributes
    ----------
    qp : str
        The backend's status of the QP whose solution was used, or, for a plan fallback,
        of the last QP tried ("not solved" when none was).
    failed : str or None
        The status of the QP that failed before the one used: the main solver's, before a
        rescue (:attr:`rescue_solver` set), or a later SQP iteration's
        (:attr:`failed_iteration` set).
    failed_iteration : int or None
        The SQP iteration (1-based) whose QP failed after an earlier one was solved.
    rescue_solver : str or None
        The rescue solver whose solution was used.
    first_step_unsafe : bool
        The solution's first step came within ``margin`` and closer: it was dropped.
    slowed : (float, float) or None
        The first step's speed (m/s) before and after it was cut to keep m_1.
    escape : (float, float) or None
        The escape check's margin (m) of the plan and of the escape taken instead.
    non_finite : bool
        A non-finite control was replaced by standing still.
    """

    qp: str = "not solved"
    failed: str | None = None
    failed_iteration: int | None = None
    rescue_solver: str | None = None
    first_step_unsafe: bool = False
    slowed: tuple[float, float] | None = None
    escape: tuple[float, float] | None = None
    non_finite: bool = False

    @property
    def events(self) -> tuple[Event, ...]:
        """The :class:`Event` s of the step, in the order they happened."""
        flags = (
            (Event.RESCUED, self.rescue_solver is not None),
            (Event.SQP_FAILED, self.failed_iteration is not None),
            (Event.FIRST_STEP_UNSAFE, self.first_step_unsafe),
            (Event.SLOWED, self.slowed is not None),
            (Event.ESCAPE, self.escape is not None),
            (Event.NON_FINITE, self.non_finite),
        )
        return tuple(event for event, happened in flags if happened)

    def __str__(self) -> str:
        """The report, e.g. "maximum iterations reached; daqp: solved; escape (margin
        -0.021 -> 0.034 m)" (the text of ``step_info()["status"]``)."""
        if self.rescue_solver is not None:
            text = f"{self.failed}; {self.rescue_solver}: {self.qp}"
        elif self.failed_iteration is not None:
            text = f"{self.qp}; SQP iteration {self.failed_iteration}: {self.failed}"
        else:
            text = self.qp
        if self.first_step_unsafe:
            text = f"{text}; first step unsafe"
        if self.slowed is not None:
            text = f"{text}; first step slowed ({self.slowed[0]:.3f} -> {self.slowed[1]:.3f} m/s)"
        if self.escape is not None:
            text = f"{text}; escape (margin {self.escape[0]:.3f} -> {self.escape[1]:.3f} m)"
        if self.non_finite:
            text = f"{text} (non-finite control replaced)"
        return text


class StepInfo(TypedDict):
    """What a controller's ``step_info()`` returns after each call: the same keys every call.

    :func:`sim.simulate` collects them, one array per key, in ``Result.info``. The
    :class:`mpc.CEC` fills every key; a controller without a QP (the GPI policy) fills
    those that apply and gives the neutral value for the others ("" , False, 0, 0.0).

    Keys
    ----
    status : str
        What the step's solver said, and what the guard did after ("solved", "maximum
        iterations reached; daqp: solved", "...; escape (margin -0.021 -> 0.034 m)").
    fallback : str
        The :class:`sim.safety.Fallback` value of how the control was obtained (``"rescue"``,
        ``"shifted"``, ``"stop"``, ``"escape"``, ``"slowed"``); ``""`` when the main
        solver's solution was used as it was.
    rescued : bool
        Whether the QP solution used is the rescue solver's.
    inaccurate : bool
        Whether the QP solution used is one the solver reported inaccurate
        (``SQPSettings.accept_inaccurate``).
    sqp_iterations : int
        QPs solved at this step.
    qp_iterations : int
        Solver iterations summed over them.
    solve_time : float
        Seconds spent in the backends at this step (wall clock: differs between runs).
    max_slack : float
        Largest constraint slack of the plan, metres (0 when every back-off is met).
    backoff : float
        κ₁, the first step's back-off in standard deviations at this step.
    risk : float
        The executed step's collision bound (``CEC.step_risk`` of its next position).
    risk_spent : float
        The sum of ``risk`` over the run so far.
    """

    status: str
    fallback: str
    rescued: bool
    inaccurate: bool
    sqp_iterations: int
    qp_iterations: int
    solve_time: float
    max_slack: float
    backoff: float
    risk: float
    risk_spent: float


@dataclass(frozen=True, eq=False)
class Plan:
    """What the controller planned at step ``k``, and the solver's report.

    Attributes
    ----------
    k : int
        The step the plan was made at.
    states : ndarray, shape (N + 1, 3)
        The measured state x_k followed by the predicted x_{k+1} ... x_{k+N}; headings are
        unwrapped along the horizon (continuous, not wrapped to [-pi, pi)).
    controls : ndarray, shape (N, 2)
        The planned controls u_k ... u_{k+N-1}; ``controls[0]`` is what was applied
        (after the fallback, if one was taken, and a clip of the solver's tolerance).
    references : ndarray, shape (N, 3)
        The references r_{k+1} ... r_{k+N} the plan was scored against, headings unwrapped.
    slacks : ndarray, shape (N,)
        The constraint slacks; a positive entry means the obstacle or box back-off of
        that step could not be met.
    solver : str
        The backend's name.
    status : Status
        How the plan was obtained, as fields (the QP's status, the rescue, the guard's
        events); ``str(plan.status)`` is the one-line report of ``step_info()["status"]``.
    success : bool
        Whether a QP solution was used (by the main solver or the rescue solver).
    rescued : bool
        Whether it was the rescue solver's (``fallback`` is then "rescue", or "slowed"
        or "escape" when that came after).
    fallback : Fallback or None
        None when the main solver's solution was used; "rescue" when the rescue solver
        solved the QP the main one failed on; "shifted" when the previous plan, shifted
        by one step, was used; "stop" for the stop-and-turn control; "escape" when the
        plan (or fallback) lingered near an obstacle and the escape check's sequence
        was executed instead (``controls[0]`` is then the escape's first control);
        "slowed" when the QP solution's first step would have entered the first
        back-off from outside it and its speed was cut to the fastest that keeps it
        (``controls[0]`` is the slowed control, ``states`` the QP's prediction).
    sqp_iterations : int
        QPs solved at this step.
    qp_iterations : int
        Solver iterations summed over those QPs (0 when the backend does not report them).
    solve_time : float
        Seconds spent in the backend (update, warm start and solve) at this step.
    objective : float
        The QP's cost at the solution, constant term included (NaN after a fallback).
    primal_residual, dual_residual : float
        The backend's residuals for the last QP (NaN when not reported).
    sqp_step : float
        Max-norm change of the decision vector in the last SQP iteration (NaN for one).
    accurate : bool
        False when the QP solution used is one the solver reported as inaccurate (see
        ``CECSettings.accept_inaccurate``); True otherwise, fallbacks included.
    """

    k: int
    states: NDArray[np.float64]
    controls: NDArray[np.float64]
    references: NDArray[np.float64]
    slacks: NDArray[np.float64]
    solver: str
    status: Status
    success: bool
    fallback: Fallback | None
    sqp_iterations: int
    qp_iterations: int
    solve_time: float
    objective: float
    primal_residual: float
    dual_residual: float
    sqp_step: float = float("nan")
    accurate: bool = True
    rescued: bool = False

    @property
    def horizon(self) -> int:
        """N, the number of predicted steps."""
        return len(self.controls)

    @property
    def max_slack(self) -> float:
        """Largest constraint slack over the horizon (0 when every back-off is met)."""
        return float(np.max(self.slacks, initial=0.0))
