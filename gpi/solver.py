"""Generalized policy iteration on the cyclic-time error MDP.

One iteration is a policy improvement followed by value updates: a backward Gauss-Seidel
sweep ``t = n_t - 1, ..., 0`` of greedy backups (each slice uses the freshest next slice,
so a sweep chains ``n_t`` backups and contracts the error by about ``gamma ** n_t``), then
``eval_sweeps - 1`` backward sweeps of the fixed greedy policy. ``eval_sweeps = 1`` is
value iteration; large values approach policy iteration.

Stopping rule: after a greedy backward sweep every slice but the last satisfies the
Bellman equation exactly (``V_t = T_t V_{t+1}`` with the final ``V_{t+1}``), so the exact
Bellman residual of the iterate is that of slice ``n_t - 1``, one extra backup. The solve
stops when ``max |T V - V| / max |V| <= tol``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import OptimizeResult

from gpi.grid import Grid
from gpi.mdp import MDP, Parameters, build
from gpi.sweeps import SliceData, greedy_backup, policy_backup, policy_matrix
from sim.scenario import Scenario
from sim.validation import check_int, check_number

__all__ = ["SolveResult", "iterate", "slice_data", "solve", "solve_mdp"]

STATUS_MESSAGES = {
    0: "converged: relative Bellman residual <= tol",
    1: "maximum number of iterations reached",
}


class SolveResult(OptimizeResult):
    """The outcome of :func:`solve`, in the style of :class:`scipy.optimize.OptimizeResult`.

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
        Seconds of each sweep.
    build_time, solve_time : float
        Seconds to build the MDP and to solve it.
    n_states, n_controls : int
    tol : float
    eval_sweeps : int
    backend : str
    """


def slice_data(mdp: MDP, t: int) -> SliceData:
    """The arrays a backup of slice ``t`` needs."""
    return SliceData(
        position=mdp.position_factors[t],
        heading=mdp.heading_dense()[t],
        state_cost=mdp.state_cost[t],
        control_cost=mdp.control_cost,
        forbidden=None if mdp.forbidden is None else mdp.forbidden[t],
    )


def iterate(
    slices: Sequence[SliceData],
    gamma: float,
    *,
    tol: float,
    max_iters: int,
    eval_sweeps: int,
    values: NDArray[np.float32] | None = None,
    progress: bool = False,
    callback: Callable[[int, float], None] | None = None,
) -> tuple[NDArray[np.float32], NDArray[np.int16], dict]:
    """GPI over cyclic slices (the single-process engine of :func:`solve`).

    Parameters
    ----------
    slices : sequence of SliceData
        One per time slice; slice t leads to slice ``(t + 1) % len(slices)``.
    gamma, tol, max_iters, eval_sweeps
        See :func:`solve`.
    values : ndarray, shape (n_t, N), optional
        Initial values (zeros by default).
    progress : bool
        Show a tqdm bar with the residual.
    callback : callable, optional
        ``callback(iteration, residual)`` after each iteration.

    Returns
    -------
    values : (n_t, N) float32
    actions : (n_t, N) int16
    info : dict
        ``nit, nsweeps, residuals, sweep_times, success``.
    """
    n_t = len(slices)
    n = slices[0].state_cost.size
    v = np.zeros((n_t, n), np.float32) if values is None else values.astype(np.float32).copy()
    actions = np.zeros((n_t, n), np.int16)
    residuals: list[float] = []
    sweep_times: list[float] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=max_iters, desc="gpi", unit="it", leave=False)
    success = False
    nit = 0
    try:
        for it in range(max_iters):
            nit = it + 1
            t0 = time.perf_counter()
            for t in range(n_t - 1, -1, -1):
                v[t], actions[t] = greedy_backup(slices[t], v[(t + 1) % n_t], gamma)
            check, _ = greedy_backup(slices[n_t - 1], v[0], gamma)
            scale = max(float(np.abs(v).max()), np.finfo(np.float32).tiny)
            residual = float(np.abs(check - v[n_t - 1]).max()) / scale
            sweep_times.append(time.perf_counter() - t0)
            residuals.append(residual)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(residual=f"{residual:.2e}")
            if callback is not None:
                callback(nit, residual)
            if residual <= tol:
                success = True
                break
            if eval_sweeps > 1:
                fixed = [policy_matrix(slices[t], actions[t]) for t in range(n_t)]
                for _ in range(eval_sweeps - 1):
                    t0 = time.perf_counter()
                    for t in range(n_t - 1, -1, -1):
                        matrix, cost = fixed[t]
                        v[t] = policy_backup(slices[t], matrix, cost, v[(t + 1) % n_t], gamma)
                    sweep_times.append(time.perf_counter() - t0)
    finally:
        if bar is not None:
            bar.close()
    info = {
        "nit": nit,
        "nsweeps": len(sweep_times),
        "residuals": residuals,
        "sweep_times": sweep_times,
        "success": success,
    }
    return v, actions, info


def _result(info: dict, mdp: MDP, tol: float, eval_sweeps: int, solve_time: float, backend: str):
    status = 0 if info["success"] else 1
    return SolveResult(
        success=info["success"],
        status=status,
        message=STATUS_MESSAGES[status],
        nit=info["nit"],
        nsweeps=info["nsweeps"],
        residual=info["residuals"][-1] if info["residuals"] else math.inf,
        residuals=info["residuals"],
        sweep_times=info["sweep_times"],
        build_time=mdp.build_time,
        solve_time=solve_time,
        n_states=mdp.n_states,
        n_controls=mdp.n_controls,
        tol=tol,
        eval_sweeps=eval_sweeps,
        backend=backend,
    )


def solve_mdp(
    mdp: MDP,
    *,
    tol: float = 1e-4,
    max_iters: int = 200,
    eval_sweeps: int = 1,
    progress: bool = False,
    values: NDArray[np.float32] | None = None,
) -> tuple[NDArray[np.float32], NDArray[np.int16], SolveResult]:
    """Solve a built :class:`MDP` in this process.

    Returns
    -------
    values : (n_t, N) float32
        The value function, slice-major, states in C order over (theta, x, y).
    actions : (n_t, N) int16
        The greedy control indices.
    result : SolveResult
    """
    tol = check_number("tol", tol, 0.0, 1.0, low_open=True, high_open=True)
    max_iters = check_int("max_iters", max_iters, 1)
    eval_sweeps = check_int("eval_sweeps", eval_sweeps, 1)
    t0 = time.perf_counter()
    slices = [slice_data(mdp, t) for t in range(mdp.n_t)]
    v, actions, info = iterate(
        slices,
        mdp.params.gamma,
        tol=tol,
        max_iters=max_iters,
        eval_sweeps=eval_sweeps,
        values=values,
        progress=progress,
    )
    return v, actions, _result(info, mdp, tol, eval_sweeps, time.perf_counter() - t0, "numpy")


def solve(
    scenario: Scenario,
    grid: Grid | None = None,
    params: Parameters | None = None,
    *,
    tol: float = 1e-4,
    max_iters: int = 200,
    eval_sweeps: int = 1,
    progress: bool = True,
    backend: str = "numpy",
    workers: int = 2,
    **kwargs,
):
    """Build the error MDP of ``scenario`` and solve it by generalized policy iteration.

    Parameters
    ----------
    scenario : Scenario
        With a periodic reference.
    grid : Grid, optional
        :meth:`Grid.default` (1 M states, 66 controls on the course) if omitted.
    params : Parameters, optional
        Costs and modelling choices, or their fields as keyword arguments.
    tol : float
        Stop when the relative Bellman residual ``max |T V - V| / max |V|`` is <= tol.
    max_iters : int
        Maximum GPI iterations (policy improvements), >= 1.
    eval_sweeps : int
        Value-update sweeps per improvement, >= 1 (1 is value iteration).
    progress : bool
        Show a tqdm progress bar with the residual.
    backend : {"numpy", "ray"}
        "ray" splits the time slices into ``workers`` blocks held by Ray actors
        (:mod:`gpi.distributed`).
    workers : int
        Number of Ray actors for ``backend="ray"``.

    Returns
    -------
    Policy
        With the solve's :class:`SolveResult` as ``policy.result``.

    Raises
    ------
    ValueError
        Naming the parameter and the value, for a bad ``tol``, ``max_iters``,
        ``eval_sweeps``, ``backend``, ``workers`` or cost parameter.
    """
    from gpi.policy import Policy

    tol = check_number("tol", tol, 0.0, 1.0, low_open=True, high_open=True)
    max_iters = check_int("max_iters", max_iters, 1)
    eval_sweeps = check_int("eval_sweeps", eval_sweeps, 1)
    if backend not in ("numpy", "ray"):
        raise ValueError(f"backend must be 'numpy' or 'ray', got {backend!r}")
    grid = Grid.default() if grid is None else grid
    if params is None:
        params = Parameters(**kwargs)
    elif kwargs:
        raise ValueError(f"give either params or keyword parameters, got both: {sorted(kwargs)}")
    if backend == "ray":
        from gpi.distributed import solve_ray

        workers = check_int("workers", workers, 1)
        return solve_ray(
            scenario,
            grid,
            params,
            tol=tol,
            max_iters=max_iters,
            eval_sweeps=eval_sweeps,
            progress=progress,
            workers=workers,
        )
    mdp = build(scenario, grid, params)
    values, actions, result = solve_mdp(
        mdp, tol=tol, max_iters=max_iters, eval_sweeps=eval_sweeps, progress=progress
    )
    return Policy(scenario, grid, params, values, actions, result=result)
