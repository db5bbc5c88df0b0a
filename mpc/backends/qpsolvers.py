"""Any solver of qpsolvers, on the same QP converted to qpsolvers' form.

Registered when ``qpsolvers`` imports: every name in ``qpsolvers.available_solvers``.
``qpsolvers`` (which imports every solver it finds) is imported on first use, not with
``mpc``.
"""

from __future__ import annotations

import functools
import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from mpc.backends.base import Backend, QPResult
from mpc.exceptions import SolverNotFound
from mpc.qp import TrackingQP


@functools.cache
def _qpsolvers() -> Any:
    """The ``qpsolvers`` module, imported on first use (None when it is not installed)."""
    try:
        import qpsolvers
    except ImportError:  # pragma: no cover - import guard
        return None
    return qpsolvers


__all__ = ["QpsolversBackend", "installed"]


def installed() -> list[str]:
    """The qpsolvers solvers installed (``qpsolvers.available_solvers``)."""
    qpsolvers = _qpsolvers()
    return [] if qpsolvers is None else list(qpsolvers.available_solvers)


class QpsolversBackend(Backend):
    """Any solver of qpsolvers, on the same QP converted to qpsolvers' form.

    Parameters
    ----------
    qp : TrackingQP
        The QP (only its structure is read here).
    name : str
        A name in ``qpsolvers.available_solvers``.
    **options
        Passed to ``qpsolvers.solve_problem`` (solver-specific settings).
    """

    def __init__(self, qp: TrackingQP, name: str, **options: Any) -> None:
        qpsolvers = _qpsolvers()
        if qpsolvers is None or name not in qpsolvers.available_solvers:
            raise SolverNotFound(name, installed())
        self.name = name
        self.options = options
        self.dense = name not in qpsolvers.sparse_solvers
        var, row = qp.layout.variables, qp.layout.rows
        # the input and slack rows become variable bounds (the input rows are in the
        # order of the controls), the obstacle and box rows inequalities, the dynamics
        # rows equalities
        self.lb = np.full(qp.layout.n_variables, -np.inf)
        self.ub = np.full(qp.layout.n_variables, np.inf)
        self.lb[var.controls.slice] = qp.lower[row.inputs.slice]
        self.ub[var.controls.slice] = qp.upper[row.inputs.slice]
        self.lb[var.slacks.slice] = 0.0
        ineq = np.r_[row.obstacles.indices().ravel(), row.box.indices().ravel()]
        self._lower_rows = ineq[np.isfinite(qp.lower[ineq])]  # a z >= lo  ->  -a z <= -lo
        self._upper_rows = ineq[np.isfinite(qp.upper[ineq])]  # a z <= up
        self._eq_rows = row.dynamics.indices().ravel()

    def problem(self, qp: TrackingQP):
        """The QP as a ``qpsolvers.Problem`` at its current values."""
        lower_rows = self._lower_rows[np.isfinite(qp.lower[self._lower_rows])]  # (screened
        # discs' rows are relaxed to −∞: left out)
        if self.dense:
            A = qp.A.toarray()
            G = np.vstack([-A[lower_rows], A[self._upper_rows]])
            Aeq = A[self._eq_rows]
            P = qp.P_full.toarray()
        else:
            A = qp.A.tocsr()
            G = sp.vstack([-A[lower_rows], A[self._upper_rows]], format="csc")
            Aeq = A[self._eq_rows].tocsc()
            P = qp.P_full
        h = np.r_[-qp.lower[lower_rows], qp.upper[self._upper_rows]]
        b = qp.lower[self._eq_rows]
        return _qpsolvers().Problem(P, qp.linear_cost.copy(), G, h, Aeq, b, self.lb, self.ub)

    def solve(self, qp, warm_primal=None, warm_dual=None) -> QPResult:
        """Build the qpsolvers problem and solve it, warm-started from ``warm_primal``.

        qpsolvers' own duals (its ``y`` for the equalities, ``z`` for the inequalities,
        ``z_box`` for the bounds) are in another convention and not returned.
        """
        t0 = time.perf_counter()
        try:
            sol = _qpsolvers().solve_problem(
                self.problem(qp), solver=self.name, initvals=warm_primal, **self.options
            )
        except Exception as exc:  # a backend crash must not crash the run
            return QPResult(None, None, f"error: {exc}", False, 0, time.perf_counter() - t0)
        elapsed = time.perf_counter() - t0
        primal = None if sol.x is None else np.asarray(sol.x, dtype=float)
        found = bool(sol.found) and primal is not None and bool(np.all(np.isfinite(primal)))
        return QPResult(
            primal=primal,
            dual=None,
            status="solved" if found else "failed",
            success=found,
            iterations=0,
            solve_time=elapsed,
            primal_residual=_safe(sol.primal_residual) if found else float("nan"),
            dual_residual=_safe(sol.dual_residual) if found else float("nan"),
        )


def _safe(fn) -> float:
    try:
        return float(fn())
    except Exception:  # pragma: no cover - residuals need all of the solution's fields
        return float("nan")
