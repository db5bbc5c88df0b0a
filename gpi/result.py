"""The outcome of a GPI solve, built in one place for every backend."""

from __future__ import annotations

import math
from collections.abc import Sequence

from scipy.optimize import OptimizeResult

__all__ = ["STATUS_MESSAGES", "SolveResult"]

STATUS_MESSAGES = {
    0: "converged: relative Bellman residual <= tol",
    1: "maximum number of iterations reached",
}


class SolveResult(OptimizeResult):
    """The outcome of :func:`gpi.solve`, in the style of :class:`scipy.optimize.OptimizeResult`.

    Attributes
    ----------
    success : bool
        Whether the relative Bellman residual reached ``tol``.
    status : int
        0 converged, 1 iteration limit.
    message : str
    nit : int
        GPI iterations (policy improvements).
    nsweeps : int
        Backward sweeps over all slices (greedy and policy-evaluation).
    residual : float
        Final relative Bellman residual ``max |T V - V| / max |V|``.
    residuals : list of float
        The residual after each iteration.
    sweep_times : list of float
        Seconds of each sweep (a greedy sweep's includes its residual backup).
    build_time, solve_time : float
        Seconds to build the MDP (for "ray": to start the actors and build their parts)
        and to solve it.
    n_states, n_controls : int
    tol : float
    eval_sweeps : int
    backend : str
        "numpy" or "ray".
    workers : int
        Processes that held the MDP: 1 for "numpy", the number of Ray actors for "ray".
    worker_peak_rss_mb : list of float
        Peak resident memory of each Ray actor's process in MB (empty for "numpy").
    """

    @classmethod
    def from_info(
        cls,
        info: dict,
        *,
        build_time: float,
        solve_time: float,
        n_states: int,
        n_controls: int,
        tol: float,
        eval_sweeps: int,
        backend: str,
        workers: int = 1,
        worker_peak_rss_mb: Sequence[float] = (),
    ) -> SolveResult:
        """The result of a run of :func:`gpi.sweeps.iterate` (its ``info`` dict)."""
        status = 0 if info["success"] else 1
        return cls(
            success=bool(info["success"]),
            status=status,
            message=STATUS_MESSAGES[status],
            nit=int(info["nit"]),
            nsweeps=int(info["nsweeps"]),
            residual=info["residuals"][-1] if info["residuals"] else math.inf,
            residuals=list(info["residuals"]),
            sweep_times=list(info["sweep_times"]),
            build_time=float(build_time),
            solve_time=float(solve_time),
            n_states=int(n_states),
            n_controls=int(n_controls),
            tol=float(tol),
            eval_sweeps=int(eval_sweeps),
            backend=backend,
            workers=int(workers),
            worker_peak_rss_mb=[float(m) for m in worker_peak_rss_mb],
        )
