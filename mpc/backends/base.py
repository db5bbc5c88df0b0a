"""The backend interface: :class:`Backend` and the result of one solve, :class:`QPResult`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mpc.qp import TrackingQP

__all__ = ["Backend", "QPResult"]


@dataclass(frozen=True, eq=False)
class QPResult:
    """One QP solve.

    Attributes
    ----------
    primal : ndarray or None
        The primal solution z, in the QP's variable layout (``qp.layout.variables``);
        None if the backend returned nothing.
    dual : ndarray or None
        The dual solution, one multiplier per row of A (``qp.layout.rows``), in OSQP's
        convention (its ``y``), when the backend gives it (for warm starts).
    status : str
        The backend's status.
    success : bool
        True when the backend reports an optimum and the primal is finite.
    iterations : int
        Solver iterations (0 when not reported).
    solve_time : float
        Seconds spent in the backend.
    primal_residual, dual_residual : float
        As reported by the backend, NaN when not.
    objective : float
        ½ zᵀ P z + cᵀ z at the primal z (c the linear cost) as reported by the backend,
        NaN when not.
    accurate : bool
        False when the backend stopped short of its tolerances but within the looser ones
        it reports as a solution (OSQP's "solved inaccurate": at its iteration cap, the
        residuals within 10 times ``eps_abs``/``eps_rel``); ``success`` is True then. The
        CEC decides what an inaccurate solution may be used for
        (``CECSettings.accept_inaccurate``).
    """

    primal: NDArray[np.float64] | None
    dual: NDArray[np.float64] | None
    status: str
    success: bool
    iterations: int
    solve_time: float
    primal_residual: float = float("nan")
    dual_residual: float = float("nan")
    objective: float = float("nan")
    accurate: bool = True


class Backend:
    """Interface of a QP backend; :meth:`solve` solves the QP as last updated.

    A backend object can be given to ``mpc.CEC(solver=...)`` instead of a name; the CEC
    calls :meth:`reset` with its freshly built QP before every run.
    """

    name: str = "backend"

    def reset(self, qp: TrackingQP) -> None:
        """Forget everything from previous solves and set up on ``qp`` (default: nothing)."""

    def limit_iterations(self, limit: int | None) -> None:
        """Cap the iterations of the following solves at ``limit`` (None: the backend's own).

        The CEC shares its iteration budget per step between the SQP iterations with
        this. Default: ignored (a backend without an iteration count).
        """

    def solve(
        self,
        qp: TrackingQP,
        warm_primal: NDArray[np.float64] | None = None,
        warm_dual: NDArray[np.float64] | None = None,
    ) -> QPResult:  # pragma: no cover - interface
        """Solve ``qp``, warm-started from ``warm_primal`` and ``warm_dual`` when given.

        The CEC passes both positionally, in the layouts of :class:`QPResult`.
        """
        raise NotImplementedError
