"""The readable reference: the same QP written in cvxpy, compiled once.

Registered when cvxpy is installed; cvxpy is heavy (seconds to import), so it is found
here and imported on first use.
"""

from __future__ import annotations

import importlib
import importlib.util
import time
from typing import Any

import numpy as np

from mpc.backends.base import Backend, QPResult
from mpc.exceptions import SolverNotFound
from mpc.qp import TrackingQP

_HAVE_CVXPY = importlib.util.find_spec("cvxpy") is not None

#: How far below the slack a screened disc's row is put (its rows must stay parameters of
#: the compiled problem, so relaxed rows get a zero normal and this offset; m)
RELAXED = 1e6

__all__ = ["CvxpyBackend", "installed"]


def installed() -> list[str]:
    """``["cvxpy"]`` when cvxpy is installed, else ``[]``."""
    return ["cvxpy"] if _HAVE_CVXPY else []


class CvxpyBackend(Backend):
    """The readable reference: the same QP written in cvxpy, compiled once.

    Parameters
    ----------
    qp : TrackingQP
        The QP (weights, limits, margins are read here; the linearisation, references
        and half-spaces become cvxpy parameters set at every solve).
    solver : str, optional
        The cvxpy solver ("CLARABEL" by default when installed).
    **options
        Passed to ``cvxpy.Problem.solve``.
    """

    name = "cvxpy"

    def __init__(self, qp: TrackingQP, solver: str | None = None, **options: Any) -> None:
        if not _HAVE_CVXPY:  # pragma: no cover
            raise SolverNotFound("cvxpy", [])
        self.cp = cp = importlib.import_module("cvxpy")
        if solver is None:
            solver = "CLARABEL" if "CLARABEL" in cp.installed_solvers() else None
        self.solver = solver
        self.options = options
        N, n_o = qp.horizon, qp.n_obstacles
        self.U = U = cp.Variable((N, 2), name="u")  # u_0 ... u_{N-1}
        self.X = X = cp.Variable((N, 3), name="x")  # x_1 ... x_N
        self.S = S = cp.Variable(N, name="s")  # slacks of x_1 ... x_N
        self.A_t = [cp.Parameter((3, 3), name=f"A_{t}") for t in range(N)]
        self.B_t = [cp.Parameter((3, 2), name=f"B_{t}") for t in range(N)]
        self.d_t = cp.Parameter((N, 3), name="d")  # c_t, plus A_0 x_0 at t = 0
        self.ref = cp.Parameter((N, 3), name="ref")
        self.normal = [cp.Parameter((N, 2), name=f"n_{j}") for j in range(n_o)]
        self.offset = cp.Parameter((N, n_o), name="offset") if n_o else None

        LQ = np.linalg.cholesky(qp.Q).T  # Q = LQᵀ LQ: keeps the problem DPP
        cost = 0
        for t in range(N):
            cost += qp.stage_weights[t] * cp.quad_form(U[t], qp.R)
            err = X[t, :2] - self.ref[t, :2]
            cost += qp.state_weights[t] * cp.sum_squares(LQ @ err)  # errᵀ Q err
            cost += qp.state_weights[t] * qp.q_heading * cp.square(X[t, 2] - self.ref[t, 2])
        scale = qp.slack_weights / qp.slack_penalty  # heavier first step
        cost += qp.slack_weights @ S + 0.5 * qp.slack_quadratic * cp.sum_squares(
            cp.multiply(np.sqrt(scale), S)
        )

        cons = [X[0] == self.B_t[0] @ U[0] + self.d_t[0]]
        for t in range(1, N):
            cons.append(X[t] == self.A_t[t] @ X[t - 1] + self.B_t[t] @ U[t] + self.d_t[t])
        cons += [
            U[:, 0] >= qp.v_range[0],
            U[:, 0] <= qp.v_range[1],
            U[:, 1] >= qp.w_range[0],
            U[:, 1] <= qp.w_range[1],
            S >= 0,
        ]
        self.margins = m = cp.Parameter(N, name="margins")
        for j in range(n_o):
            lhs = cp.sum(cp.multiply(self.normal[j], X[:, :2]), axis=1)
            cons.append(lhs + S >= self.offset[:, j] + m)
        xmin, xmax, ymin, ymax = qp.bounds
        cons += [
            X[:, 0] + S >= xmin + m,
            X[:, 0] - S <= xmax - m,
            X[:, 1] + S >= ymin + m,
            X[:, 1] - S <= ymax - m,
        ]
        self.problem = cp.Problem(cp.Minimize(cost), cons)

    def _set_parameters(self, qp: TrackingQP) -> None:
        A, B, c = qp.dynamics()
        d = c.copy()
        d[0] += A[0] @ qp.x0
        for t in range(qp.horizon):
            self.A_t[t].value = A[t]
            self.B_t[t].value = B[t]
        self.d_t.value = d
        self.ref.value = qp.references
        screened = set(qp.screened)  # a screened disc's rows: 0 >= −RELAXED − s
        for j, param in enumerate(self.normal):
            param.value = np.zeros((qp.horizon, 2)) if j in screened else qp.normals[:, j, :]
        if self.offset is not None:
            offsets = qp.offsets.copy()
            offsets[:, list(screened)] = -RELAXED
            self.offset.value = offsets
        self.margins.value = qp.margins

    def solve(self, qp, warm_primal=None, warm_dual=None) -> QPResult:
        """Set the parameters from the QP's last update and solve (no warm start)."""
        t0 = time.perf_counter()
        try:  # setting a parameter to NaN raises too
            self._set_parameters(qp)
            self.problem.solve(solver=self.solver, **self.options)
        except Exception as exc:  # cvxpy.SolverError and friends
            return QPResult(None, None, f"error: {exc}", False, 0, time.perf_counter() - t0)
        elapsed = time.perf_counter() - t0
        status = str(self.problem.status)
        if self.U.value is None:
            return QPResult(None, None, status, False, 0, elapsed)
        z = qp.pack(self.U.value, self.X.value, self.S.value)
        success = status == self.cp.OPTIMAL and bool(np.all(np.isfinite(z)))
        stats = self.problem.solver_stats
        iters = int(stats.num_iters) if stats is not None and stats.num_iters else 0
        return QPResult(z, None, status, success, iters, elapsed)
