"""The result of one control call: the predicted trajectory and how it was obtained."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import TypedDict

import numpy as np
from numpy.typing import NDArray

__all__ = ["Fallback", "Plan", "StepInfo"]


class Fallback(str, Enum):
    """How a step's control was obtained when the main solver's solution was not used.

    A ``str`` enum: ``Fallback.STOP == "stop"``.
    """

    RESCUE = "rescue"  #: the rescue solver solved the QP the main one failed on
    SHIFTED = "shifted"  #: the previous plan, shifted by one step
    STOP = "stop"  #: stop (or drive away when that gains clearance) and turn
    ESCAPE = "escape"  #: the plan lingered near an obstacle; an escape sequence instead
    SLOWED = "slowed"  #: the plan's first step entered the first back-off; its speed cut

    def __str__(self) -> str:
        return self.value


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
        The :class:`Fallback` value of how the control was obtained (``"rescue"``,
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
    status : str
        The backend's status of the QP whose solution was used ("solved", ...); after a
        rescue, the main solver's status, then the rescue solver's ("maximum iterations
        reached; daqp: solved"); when a later SQP iteration failed, its status is
        appended; a fault says what it was ("error: RuntimeError: ...", "invalid data:
        non-finite values in linear_cost", "solved (solution of shape (53,), expected
        (54,))").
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
    status: str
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
