"""Finite-horizon backward induction: GPI on a scenario whose reference is not periodic.

Over a run of ``T = scenario.steps`` steps the time index of the error MDP is the step
itself, ``t = 0 .. T``, and nothing cycles: ``V_t = min_u l_t(., u) + gamma E[V_{t+1}]``
is exact after one backward sweep ``t = T - 1, ..., 0`` (no iteration, no residual). The
terminal value ``V_T`` is the infinite-horizon value of the reference *held* at its last
point ``r_T`` — what an open path does after its end (:class:`sim.Waypoints` holds its
last point): a one-slice MDP from ``r_T`` to ``r_T``, solved by value iteration with
:func:`gpi.sweeps.iterate` to ``tol``. So the policy keeps tracking sensibly up to the
last step instead of ignoring what comes after it.

Moving obstacles (:mod:`sim.obstacles`, known exactly): slice t's unsafe nodes and costs
are computed against the discs where they are at step t, its forbidden speeds against
them at step t + 1 (:func:`gpi.mdp.costs`); the terminal slice holds them where they are
at step T. A scenario with moving obstacles is solved here even when its reference is
periodic (the obstacles do not repeat with it).

The slices are built and backed up in chunks of :func:`gpi.mdp.slice_chunks`, last chunk
first, so only one chunk's spreads are held at a time (the peak memory of a periodic build
of one chunk); what is kept is ``(T + 1)`` slices of values (float32) and greedy controls
(int16).
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from gpi.grid import Grid
from gpi.mdp import Parameters, SliceChunk, build_chunks, check_solve_size, slice_chunks
from gpi.result import SolveResult
from gpi.sweeps import LocalEngine, SliceData, greedy_backup, iterate
from sim.scenario import Scenario

__all__ = ["backward_induction", "held_reference_slice"]


def _slices(chunk: SliceChunk) -> list[SliceData]:
    """The backup data of each slice of ``chunk`` (all headings)."""
    y_t = np.ascontiguousarray(chunk.y_spread_t)
    return [
        SliceData(
            heading=chunk.heading_spread[i],
            x_spread=chunk.x_spread[i],
            y_spread_t=y_t[i],
            state_cost=chunk.state_cost[i],
            control_cost=chunk.control_cost,
            forbidden=None if chunk.forbidden is None else chunk.forbidden[i],
        )
        for i in range(chunk.stop - chunk.start)
    ]


def held_reference_slice(
    scenario: Scenario,
    grid: Grid,
    params: Parameters,
    reference: NDArray[np.float64],
    step: int = 0,
) -> SliceData:
    """The one-slice MDP of a reference that stays at ``reference`` (x, y, theta); moving
    obstacles held where they are at ``step``."""
    refs = np.stack([np.asarray(reference, dtype=float)] * 2)
    return _slices(next(build_chunks(scenario, grid, params, refs, step_offset=step)))[0]


def backward_induction(
    scenario: Scenario,
    grid: Grid,
    params: Parameters,
    *,
    tol: float,
    max_iters: int,
    progress: bool = False,
) -> tuple[NDArray[np.float32], NDArray[np.int16], SolveResult]:
    """Values and greedy controls of every step ``0 .. T`` of ``scenario``'s run.

    Parameters
    ----------
    scenario : Scenario
        Any reference (periodic or not); ``T = scenario.steps``.
    grid, params
        As for :func:`gpi.solve`.
    tol, max_iters
        Of the terminal slice's value iteration (see the module docstring).
    progress : bool
        A tqdm bar for the terminal slice's iterations.

    Returns
    -------
    values : (T + 1, N) float32
    actions : (T + 1, N) int16
        Slice ``T`` is the terminal (held-reference) slice.
    result : SolveResult
        ``nit``/``residuals`` are the terminal slice's; ``nsweeps`` counts the one
        backward sweep too.

    Raises
    ------
    ValueError
        If the solve would need more than :data:`gpi.mdp.MAX_SOLVE_BYTES`
        (:func:`gpi.mdp.check_solve_size`).
    """
    t0 = time.perf_counter()
    n_steps = scenario.steps
    check_solve_size(grid, n_steps + 1, finite=True)
    refs = scenario.references(np.arange(n_steps + 1))
    held = held_reference_slice(scenario, grid, params, refs[-1], step=n_steps)
    terminal = LocalEngine([held], params.gamma)
    info = iterate(
        terminal, tol=tol, max_iters=max_iters, eval_sweeps=1, progress=progress, desc="gpi V_T"
    )
    n = grid.states_per_slice
    values = np.empty((n_steps + 1, n), np.float32)
    actions = np.empty((n_steps + 1, n), np.int16)
    values[-1], actions[-1] = (a[0] for a in terminal.solution())
    build_time = 0.0
    t_sweep = time.perf_counter()
    last_first = slice_chunks(n_steps, grid)[::-1]
    chunks = build_chunks(scenario, grid, params, refs, chunks=last_first)
    while True:
        tb = time.perf_counter()
        chunk = next(chunks, None)
        if chunk is None:
            break
        data = _slices(chunk)
        build_time += time.perf_counter() - tb
        for t in range(chunk.stop - 1, chunk.start - 1, -1):
            values[t], actions[t] = greedy_backup(
                data[t - chunk.start], values[t + 1], params.gamma
            )
    info["nsweeps"] += 1
    info["sweep_times"].append(time.perf_counter() - t_sweep - build_time)
    total = time.perf_counter() - t0
    result = SolveResult.from_info(
        info,
        build_time=build_time,
        solve_time=total - build_time,
        n_states=(n_steps + 1) * n,
        n_controls=grid.n_controls,
        tol=tol,
        eval_sweeps=1,
        backend="numpy",
    )
    result["horizon"] = "finite"
    return values, actions, result
