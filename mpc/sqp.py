"""One step's sequential QPs, within the step's iteration budget.

:func:`run` solves the tracking QP linearised about the nominal, re-linearises about the
solution and solves again while the plan moves more than ``sqp_tol``, up to ``sqp_iters``
QPs sharing ``iteration_budget`` solver iterations (a second QP gets what the first left,
and none is started with fewer than :data:`MIN_QP_ITERATIONS`). A first QP that stops
short of a usable solution continues from its iterate with the rest of the budget. What
happens when no solution is usable is the guard's (:mod:`mpc.guard`).

Every backend call goes through :func:`solve_contained`, which turns any way a backend
can fail (an exception, a missing, wrong-sized or non-finite solution) into a failed
:class:`mpc.backends.QPResult` whose status says what happened.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from mpc.backends import Backend, QPResult
from mpc.qp import TrackingQP
from mpc.settings import SQPSettings

__all__ = ["MIN_QP_ITERATIONS", "SQPOutcome", "checked", "run", "solve_contained"]

#: A later SQP iteration is not started with fewer solver iterations left in the step's
#: ``iteration_budget`` (OSQP checks termination every 5; warm-started QPs mostly converge
#: in 15-30).
MIN_QP_ITERATIONS = 25


@dataclass(eq=False, slots=True)
class SQPOutcome:
    """What one step's SQP iterations gave.

    Attributes
    ----------
    best : QPResult or None
        The last usable solution (None when the first QP failed).
    last : QPResult
        The last QP's result (``best`` itself, or the later iteration that failed).
    iterations : int
        SQP iterations made (the failed one included).
    qp_iterations : int
        Solver iterations summed over them.
    solve_time : float
        Seconds in the backend.
    sqp_step : float
        Max-norm change of the plan in the last usable iteration (NaN if none).
    objective : float
        The cost at ``best``, constant term included (NaN if none).
    """

    best: QPResult | None
    last: QPResult
    iterations: int
    qp_iterations: int
    solve_time: float
    sqp_step: float
    objective: float


def solve_contained(
    backend: Backend,
    qp: TrackingQP,
    warm_primal: NDArray[np.float64] | None,
    warm_dual: NDArray[np.float64] | None,
    limit: int | None = None,
) -> QPResult:
    """``backend.solve`` with every way it can fail turned into a failed QPResult.

    ``limit`` caps the backend's iterations (``Backend.limit_iterations``, when the
    backend has it; None restores its own cap). An exception, a missing, wrong-sized or
    non-finite primal solution all give ``success=False`` with a status saying what
    happened; a wrong-sized or non-finite dual is dropped (it only warm-starts).
    """
    t0 = time.perf_counter()
    try:
        limit_iterations = getattr(backend, "limit_iterations", None)
        if limit_iterations is not None:
            limit_iterations(limit)
        result = backend.solve(qp, warm_primal, warm_dual)
    except Exception as exc:  # a backend fault must not end the run
        status = f"error: {type(exc).__name__}: {exc}"
        return QPResult(None, None, status, False, 0, time.perf_counter() - t0)
    if not isinstance(result, QPResult):
        status = f"error: the backend returned {type(result).__name__}, not a QPResult"
        return QPResult(None, None, status, False, 0, time.perf_counter() - t0)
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


def checked(
    result: QPResult,
    accept_inaccurate: bool,
    keeps_first_step: Callable[[float], bool],
    first_speed: Callable[[QPResult], float],
) -> QPResult:
    """``result``, failed unless it is accurate or may be used inaccurate.

    An inaccurate solution is used (``accept_inaccurate``) only when its first control
    keeps the exact next position at m_1 − margin or further (``keeps_first_step`` of
    its first speed).
    """
    if not result.success or result.accurate:
        return result
    if not accept_inaccurate:
        return replace(result, success=False)
    if keeps_first_step(first_speed(result)):
        return result
    return replace(result, success=False, status=f"{result.status} (first step inside m_1)")


def run(
    qp: TrackingQP,
    backend: Backend,
    settings: SQPSettings,
    x: NDArray[np.float64],
    refs: NDArray[np.float64],
    nominal: tuple[NDArray[np.float64], NDArray[np.float64]],
    warm: tuple[NDArray[np.float64], NDArray[np.float64]],
    keeps_first_step: Callable[[float], bool],
) -> SQPOutcome:
    """The step's SQP iterations from the ``nominal`` (states, controls) and ``warm`` start.

    Leaves ``qp`` at the last linearisation (the first one when the first QP failed, so a
    rescue solver solves the same QP).
    """
    states, controls = nominal
    z0, y0 = warm
    speed = _first_speed(qp)
    solve_time, qp_iters = 0.0, 0
    best: QPResult | None = None
    sqp_step = float("nan")
    budget = settings.iteration_budget
    accept = settings.accept_inaccurate
    for it in range(settings.sqp_iters):
        qp.update(x, states, controls, refs)
        limit = None if budget is None or it == 0 else budget - qp_iters
        result = checked(
            solve_contained(backend, qp, z0, y0, limit), accept, keeps_first_step, speed
        )
        solve_time += result.solve_time
        qp_iters += result.iterations
        left = None if budget is None else budget - qp_iters
        if (
            it == 0
            and not result.success
            and result.primal is not None
            and left is not None
            and left >= MIN_QP_ITERATIONS
        ):
            # stopped short of a usable solution: the rest of the budget on the same
            # solver, from where it stopped, before the rescue solver
            more = solve_contained(backend, qp, result.primal, result.dual, left)
            more = checked(more, accept, keeps_first_step, speed)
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
            sqp_step <= settings.sqp_tol
            or it + 1 == settings.sqp_iters
            or not result.accurate  # it stopped at the cap: no more QPs this step
            or (budget is not None and budget - qp_iters < MIN_QP_ITERATIONS)
        ):
            break
        states = np.vstack([x, x_new])
        controls = u_new
        z0, y0 = result.primal, result.dual
    objective = float("nan")
    if best is not None:  # (the cost's constant term is the same for every iteration)
        objective = (
            best.objective + qp.constant_cost()
            if math.isfinite(best.objective)
            else qp.objective(best.primal)
        )
    return SQPOutcome(best, result, it + 1, qp_iters, solve_time, sqp_step, objective)


def _first_speed(qp: TrackingQP) -> Callable[[QPResult], float]:
    controls = qp.layout.variables.controls

    def speed(result: QPResult) -> float:
        return controls.view(result.primal)[0][0]

    return speed
