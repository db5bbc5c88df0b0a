"""Generalized policy iteration on the cyclic-time error MDP, in this process.

One iteration is a policy improvement followed by value updates: a backward Gauss-Seidel
sweep ``t = n_t - 1, ..., 0`` of greedy backups (each slice uses the freshest next slice,
so a sweep chains ``n_t`` backups and contracts the error by about ``gamma ** n_t``), then
``eval_sweeps - 1`` backward sweeps of the fixed greedy policy. ``eval_sweeps = 1`` is
value iteration; large values approach policy iteration. The loop is
:func:`gpi.sweeps.iterate`, shared with the Ray backend (:mod:`gpi.distributed`).

Stopping rule: after a greedy backward sweep every slice but the last satisfies the
Bellman equation exactly (``V_t = T_t V_{t+1}`` with the final ``V_{t+1}``), so the exact
Bellman residual of the iterate is that of slice ``n_t - 1``, one extra backup. The solve
stops when ``max |T V - V| / max |V| <= tol``.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from gpi.backward import backward_induction
from gpi.distributed import solve_ray
from gpi.grid import Grid
from gpi.mdp import MDP, Parameters, build, check_solve_size, memory_named
from gpi.policy import Policy
from gpi.result import SolveResult
from gpi.sweeps import LocalEngine, SliceData, iterate
from sim.scenario import Scenario
from sim.validation import check_bool, check_instance, check_int, check_number

__all__ = ["BACKENDS", "check_options", "slice_data", "solve", "solve_mdp"]

#: The values of ``solve(backend=...)``.
BACKENDS = ("numpy", "ray")


def check_options(tol: float, max_iters: int, eval_sweeps: int) -> tuple[float, int, int]:
    """The validated solver options (a ValueError naming a bad one)."""
    tol = check_number("tol", tol, 0.0, 1.0, low_open=True, high_open=True)
    max_iters = check_int("max_iters", max_iters, 1)
    eval_sweeps = check_int("eval_sweeps", eval_sweeps, 1)
    return tol, max_iters, eval_sweeps


def slice_data(mdp: MDP, t: int) -> SliceData:
    """The arrays a backup of slice ``t`` needs (views of the MDP's, all headings)."""
    return SliceData(
        heading=mdp.heading_spread[t],
        x_spread=mdp.x_spread[t],
        y_spread_t=mdp.y_spread_t[t],
        state_cost=mdp.state_cost[t],
        control_cost=mdp.control_cost,
        forbidden=None if mdp.forbidden is None else mdp.forbidden[t],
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

    ``tol``, ``max_iters``, ``eval_sweeps`` and ``progress`` (a bool) as for :func:`solve`
    (a ValueError, a TypeError for a ``progress`` that is not a bool, names a bad one).

    Returns
    -------
    values : (n_t, N) float32
        The value function, slice-major, states in C order over (theta, x, y).
    actions : (n_t, N) int16
        The greedy control indices.
    result : SolveResult
    """
    tol, max_iters, eval_sweeps = check_options(tol, max_iters, eval_sweeps)
    progress = check_bool("progress", progress)
    t0 = time.perf_counter()
    engine = LocalEngine([slice_data(mdp, t) for t in range(mdp.n_t)], mdp.params.gamma, values)
    info = iterate(engine, tol=tol, max_iters=max_iters, eval_sweeps=eval_sweeps, progress=progress)
    v, actions = engine.solution()
    result = SolveResult.from_info(
        info,
        build_time=mdp.build_time,
        solve_time=time.perf_counter() - t0,
        n_states=mdp.n_states,
        n_controls=mdp.n_controls,
        tol=tol,
        eval_sweeps=eval_sweeps,
        backend="numpy",
    )
    return v, actions, result


def _checked(
    scenario: Scenario,
    grid: Grid | None,
    params: Parameters | None,
    backend: str,
    kwargs: dict,
    options: tuple,
) -> tuple[Grid, Parameters, tuple[float, int, int]]:
    """:func:`solve`'s arguments checked: the grid, the parameters and (tol, max_iters,
    eval_sweeps)."""
    check_instance("scenario", scenario, Scenario, "a sim.Scenario")
    options = check_options(*options)
    if not isinstance(backend, str) or backend not in BACKENDS:
        raise ValueError(f"backend must be 'numpy' or 'ray', got {backend!r}")
    grid = Grid.default() if grid is None else grid
    check_instance("grid", grid, Grid, "a gpi.Grid")
    if params is None:
        params = Parameters(**kwargs)
    elif kwargs:
        raise ValueError(f"give either params or keyword parameters, got both: {sorted(kwargs)}")
    check_instance("params", params, Parameters, "a gpi.Parameters")
    if backend == "ray" and (scenario.period is None or scenario.moving_obstacles):
        raise ValueError(
            "backend='ray' solves periodic references without moving obstacles only; "
            "this scenario is one backward sweep (gpi.backward), use backend='numpy'"
        )
    return grid, params, options


def _finite(scenario: Scenario) -> bool:
    """Whether ``scenario`` is solved by finite-horizon backward induction."""
    return scenario.period is None or bool(scenario.moving_obstacles)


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
) -> Policy:
    """Build the error MDP of ``scenario`` and solve it by generalized policy iteration.

    Parameters
    ----------
    scenario : Scenario
        A periodic reference is solved as the infinite-horizon cyclic MDP by GPI; any
        other, and any scenario with moving obstacles, by finite-horizon backward
        induction over the run's ``steps`` (:mod:`gpi.backward`: one backward sweep,
        exact; each slice against the moving obstacles at its step), numpy backend only.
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
        Show a tqdm progress bar with the residual; ``True`` or ``False`` (Python or
        numpy), checked with every backend.
    backend : {"numpy", "ray"}
        "ray" splits every slice's headings over ``workers`` Ray actors that back up
        their parts at the same time (:mod:`gpi.distributed`).
    workers : int
        Number of Ray actors for ``backend="ray"``, an int >= 1 (Python or numpy),
        checked with every backend; the numpy backend runs in this process whatever it
        is (``result.workers`` is 1).

    Returns
    -------
    Policy
        With the solve's :class:`SolveResult` as ``policy.result``.

    Raises
    ------
    ValueError
        Naming the parameter and the value, for a bad ``tol``, ``max_iters``,
        ``eval_sweeps``, ``backend``, ``workers`` (below 1) or cost parameter; for a
        ``grid`` whose solve would need more than :data:`gpi.mdp.MAX_SOLVE_BYTES`
        (64 GiB by :func:`gpi.mdp.solve_bytes`, for the scenario's slices: its period,
        or ``steps + 1`` for a finite horizon), before anything is allocated.
    TypeError
        (a :class:`sim.validation.WrongTypeError`, also a ValueError) for a ``workers``
        that is not an int (a bool, float, str or None) or a ``progress`` that is not a
        bool; a plain TypeError for a ``scenario``, ``grid`` or ``params`` of the wrong
        class.
    MemoryError
        If the machine cannot allocate what the solve needs (under the limit); the
        message names the grid and the estimate.
    """
    grid, params, (tol, max_iters, eval_sweeps) = _checked(
        scenario, grid, params, backend, kwargs, (tol, max_iters, eval_sweeps)
    )
    workers = check_int("workers", workers, 1)
    progress = check_bool("progress", progress)
    finite = _finite(scenario)
    n_t = scenario.steps + 1 if finite else int(scenario.period)
    check_solve_size(grid, n_t, finite=finite, local=backend != "ray")
    with memory_named(grid, n_t, finite=finite):
        return _solve_checked(
            scenario, grid, params, finite, backend, workers, tol, max_iters, eval_sweeps, progress
        )


def _solve_checked(
    scenario: Scenario,
    grid: Grid,
    params: Parameters,
    finite: bool,
    backend: str,
    workers: int,
    tol: float,
    max_iters: int,
    eval_sweeps: int,
    progress: bool,
) -> Policy:
    """:func:`solve` once its arguments are checked: backward induction for a finite
    horizon, else GPI on the numpy or the Ray backend."""
    if finite:
        values, actions, result = backward_induction(
            scenario, grid, params, tol=tol, max_iters=max_iters, progress=progress
        )
        return Policy(scenario, grid, params, values, actions, result=result)
    if backend == "ray":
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
