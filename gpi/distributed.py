"""A Ray backend for :func:`gpi.solve`: time slices split into blocks held by actors.

Each actor builds and keeps only its own block of consecutive time slices (their sparse
factors, costs, values and greedy controls), so the memory of a grid is spread over the
actors, and the actors may live on the nodes of a cluster. A backward Gauss-Seidel sweep
runs the blocks in turn from the last to the first: each block sweeps its slices starting
from the first slice of the next block and hands its own first slice to the previous block.
Only these boundary slices (N floats each) move between actors, passed actor to actor as
Ray object references without a round trip through the driver. The iterates are the same
as the single-process solver's, so the values agree to float rounding.

Ray connects to the cluster named by ``RAY_ADDRESS`` when it is set and starts a local
one otherwise (``pip install -e '.[ray]'``).
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
from numpy.typing import NDArray

from gpi.grid import Grid
from gpi.mdp import Parameters, build_slice, costs
from gpi.sweeps import SliceData, greedy_backup, policy_backup, policy_matrix
from sim.parallel import init_ray
from sim.scenario import Scenario
from sim.validation import check_int

__all__ = ["SliceBlock", "solve_ray", "split_blocks"]


def split_blocks(n_t: int, workers: int) -> list[tuple[int, int]]:
    """Split ``range(n_t)`` into ``min(workers, n_t)`` contiguous near-equal blocks."""
    workers = check_int("workers", workers, 1)
    edges = np.linspace(0, n_t, min(workers, n_t) + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in itertools.pairwise(edges)]


class SliceBlock:
    """The slices ``start .. stop - 1`` of the MDP, their values and greedy controls.

    Used as a Ray actor by :func:`solve_ray`; plain Python otherwise (for tests).
    """

    def __init__(
        self, scenario: Scenario, grid: Grid, params: Parameters, start: int, stop: int
    ) -> None:
        t0 = time.perf_counter()
        n_t = scenario.period
        refs = scenario.references(np.arange(n_t + 1))
        state_cost, control_cost, forbidden, _ = costs(scenario, grid, params, refs[start:stop])
        self.gamma = params.gamma
        self.start, self.stop = start, stop
        self.slices: list[SliceData] = []
        for i, t in enumerate(range(start, stop)):
            position, heading = build_slice(scenario, grid, params, t, refs)
            self.slices.append(
                SliceData(
                    position=position,
                    heading=heading.toarray().reshape(grid.n_w, grid.n_theta, grid.n_theta),
                    state_cost=state_cost[i],
                    control_cost=control_cost,
                    forbidden=None if forbidden is None else forbidden[i],
                )
            )
        n = grid.states_per_slice
        self.values = np.zeros((stop - start, n), np.float32)
        self.actions = np.zeros((stop - start, n), np.int16)
        self._fixed: list | None = None
        self.build_time = time.perf_counter() - t0
        self.nbytes = sum(
            s.position.data.nbytes + s.position.indices.nbytes + s.position.indptr.nbytes
            for s in self.slices
        )

    def info(self) -> dict:
        """Build time and bytes of this block's factors."""
        return {"build_time": self.build_time, "nbytes": self.nbytes, "slices": len(self.slices)}

    def greedy_sweep(self, v_next: NDArray[np.float32]) -> NDArray[np.float32]:
        """Greedy backups of the block's slices from the last to the first.

        ``v_next`` is the values of slice ``stop`` (mod n_t); returns those of ``start``.
        """
        self._fixed = None
        nxt = v_next
        for i in range(len(self.slices) - 1, -1, -1):
            self.values[i], self.actions[i] = greedy_backup(self.slices[i], nxt, self.gamma)
            nxt = self.values[i]
        return self.values[0].copy()

    def policy_sweep(self, v_next: NDArray[np.float32]) -> NDArray[np.float32]:
        """Backups of the current greedy controls, from the last slice to the first."""
        if self._fixed is None:
            self._fixed = [policy_matrix(s, a) for s, a in zip(self.slices, self.actions)]
        nxt = v_next
        for i in range(len(self.slices) - 1, -1, -1):
            matrix, cost = self._fixed[i]
            self.values[i] = policy_backup(self.slices[i], matrix, cost, nxt, self.gamma)
            nxt = self.values[i]
        return self.values[0].copy()

    def last_residual(self, v_next: NDArray[np.float32]) -> float:
        """``max |T V - V|`` of the block's last slice given the next slice's values."""
        check, _ = greedy_backup(self.slices[-1], v_next, self.gamma)
        return float(np.abs(check - self.values[-1]).max())

    def max_abs(self) -> float:
        """``max |V|`` over the block."""
        return float(np.abs(self.values).max())

    def first_values(self) -> NDArray[np.float32]:
        """The values of the block's first slice."""
        return self.values[0].copy()

    def solution(self) -> tuple[NDArray[np.float32], NDArray[np.int16]]:
        """The block's values and greedy controls."""
        return self.values, self.actions


def solve_ray(
    scenario: Scenario,
    grid: Grid,
    params: Parameters,
    *,
    tol: float,
    max_iters: int,
    eval_sweeps: int,
    progress: bool,
    workers: int,
):
    """GPI with the time slices split over ``workers`` Ray actors (see the module doc).

    Returns
    -------
    Policy
        With ``policy.result.backend == "ray"``; the values equal the single-process
        solve's to float rounding.
    """
    from gpi.policy import Policy
    from gpi.solver import STATUS_MESSAGES, SolveResult

    ray = init_ray("backend='ray'")
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a sim.Scenario, got {type(scenario).__name__}")
    if scenario.period is None:
        raise ValueError("scenario.reference must be periodic (period not None) for gpi")
    blocks = split_blocks(scenario.period, workers)
    remote = ray.remote(SliceBlock)
    t0 = time.perf_counter()
    actors = [remote.remote(scenario, grid, params, a, b) for a, b in blocks]
    infos = ray.get([actor.info.remote() for actor in actors])
    build_time = time.perf_counter() - t0

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=max_iters, desc="gpi[ray]", unit="it", leave=False)
    residuals: list[float] = []
    sweep_times: list[float] = []
    success = False
    nit = 0
    t_solve = time.perf_counter()
    try:
        first = actors[0].first_values.remote()
        for it in range(max_iters):
            nit = it + 1
            ts = time.perf_counter()
            boundary = first
            for actor in reversed(actors):
                boundary = actor.greedy_sweep.remote(boundary)
            first = boundary
            diff = actors[-1].last_residual.remote(first)
            scale = max(ray.get([a.max_abs.remote() for a in actors]))
            residual = ray.get(diff) / max(scale, np.finfo(np.float32).tiny)
            sweep_times.append(time.perf_counter() - ts)
            residuals.append(residual)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(residual=f"{residual:.2e}")
            if residual <= tol:
                success = True
                break
            for _ in range(eval_sweeps - 1):
                ts = time.perf_counter()
                boundary = first
                for actor in reversed(actors):
                    boundary = actor.policy_sweep.remote(boundary)
                first = boundary
                ray.get(first)
                sweep_times.append(time.perf_counter() - ts)
        parts = ray.get([a.solution.remote() for a in actors])
    finally:
        if bar is not None:
            bar.close()
        for actor in actors:
            ray.kill(actor)
    values = np.concatenate([p[0] for p in parts])
    actions = np.concatenate([p[1] for p in parts])
    status = 0 if success else 1
    result = SolveResult(
        success=success,
        status=status,
        message=STATUS_MESSAGES[status],
        nit=nit,
        nsweeps=len(sweep_times),
        residual=residuals[-1] if residuals else math.inf,
        residuals=residuals,
        sweep_times=sweep_times,
        build_time=build_time,
        solve_time=time.perf_counter() - t_solve,
        n_states=scenario.period * grid.states_per_slice,
        n_controls=grid.n_controls,
        tol=tol,
        eval_sweeps=eval_sweeps,
        backend="ray",
        workers=len(actors),
        block_bytes=[i["nbytes"] for i in infos],
    )
    return Policy(scenario, grid, params, values, actions, result=result)
