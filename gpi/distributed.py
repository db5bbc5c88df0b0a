"""A Ray backend for :func:`gpi.solve`: every slice's headings split over actors working at once.

The error states of a slice are split by heading into ``workers`` contiguous ranges, one per
Ray actor (:class:`HeadingBlock`). An actor builds and keeps only its range of every slice:
the position spreads, the costs, the forbidden controls, the values and the greedy
controls, so each holds about ``1 / workers`` of the MDP; it holds the heading spreads
whole (``n_t * n_w * n_theta**2`` float32, 10 MB on ``fine``), because its backup mixes
the next slice over all headings with the same product as the single-process backup and
keeps its rows (BLAS rounds a row differently with the number of rows multiplied). A
backup of slice t needs the whole next slice ``V_{t+1}`` (the heading spread mixes all
headings) but writes only the actor's range, so in a backward sweep all the actors back up
their ranges of slice t *at the same time*; each then receives the others' new parts of
``V_t`` (``N / workers`` float32 each) and goes on to slice ``t - 1``. The driver submits
a whole sweep as a chain of Ray tasks whose arguments are the previous slice's object
references, so the parts go actor to actor through the object store, never through the
driver; it waits only for the residual at the end of a greedy sweep.

The iterates are bit for bit those of the single-process Gauss-Seidel solve (the same
backups, split by rows: the values, greedy controls and residuals are equal, tests on
``Grid.small()``), and the loop is the same :func:`gpi.sweeps.iterate`.

Ray connects to the cluster named by ``RAY_ADDRESS`` when it is set and starts a local one
otherwise (:func:`sim.lab.parallel.init_ray`). Per backup of a slice each actor sends its part
(``4 N / workers`` bytes) to every other actor; per sweep that is
``n_t * 4 N * (workers - 1)`` bytes in all (32 MB per sweep for 8 M states and 2 actors),
plus two floats per actor for the residual.
"""

from __future__ import annotations

import itertools
import resource
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpi.grid import Grid
from gpi.mdp import Parameters, build_chunks, check_scenario
from gpi.policy import Policy
from gpi.result import SolveResult
from gpi.sweeps import SliceData, greedy_backup, iterate, policy_backup
from sim.lab.parallel import init_ray
from sim.scenario import Scenario
from sim.validation import check_int

__all__ = ["HeadingBlock", "RayEngine", "solve_ray", "split_headings"]


def split_headings(n_theta: int, workers: int) -> list[tuple[int, int]]:
    """Split ``range(n_theta)`` into ``min(workers, n_theta)`` contiguous near-equal ranges."""
    workers = check_int("workers", workers, 1)
    edges = np.linspace(0, n_theta, min(workers, n_theta) + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in itertools.pairwise(edges)]


def _to_band(dense: NDArray[np.float32]) -> tuple[NDArray[np.uint16], NDArray[np.float32]]:
    """The rows of ``dense`` (..., n, n) as their ``w`` largest entries, ``w`` the most
    non-zeros of any row: (column indices, values), each (..., n, w); exact — every
    non-zero is kept, and the indices of a row are distinct (padding columns hold 0)."""
    width = max(int((dense != 0).sum(axis=-1).max()), 1)
    order = np.argsort(-dense, axis=-1, kind="stable")[..., :width]
    return order.astype(np.uint16), np.take_along_axis(dense, order, axis=-1)


def _from_band(
    index: NDArray[np.uint16], values: NDArray[np.float32], n: int
) -> NDArray[np.float32]:
    """The dense (..., n, n) rows of a :func:`_to_band` pair, bit for bit."""
    dense = np.zeros((*index.shape[:-1], n), np.float32)
    np.put_along_axis(dense, index.astype(np.intp), values, axis=-1)
    return dense


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


class HeadingBlock:
    """The headings ``start .. stop - 1`` of every slice: their spreads, costs and values.

    Used as a Ray actor by :func:`solve_ray`; plain Python otherwise (for tests). The
    backups take the next slice's values as the parts of all the blocks, in heading order.
    """

    def __init__(
        self, scenario: Scenario, grid: Grid, params: Parameters, start: int, stop: int
    ) -> None:
        t0 = time.perf_counter()
        n_t = check_scenario(scenario)
        refs = scenario.references(np.arange(n_t + 1))
        n_th, n_x, n_y = grid.slice_shape
        n_k, n_xy = stop - start, n_x * n_y
        self.gamma = params.gamma
        self.start, self.stop = start, stop
        self.heading = np.empty((n_t, grid.n_w, n_th, n_th), np.float32)  # all rows
        # the 1-D position spreads, banded per slice (about 10 of 41 entries a row are
        # non-zero on `fine`): (column indices, probabilities), made dense per backup
        self.x_band: list[tuple[NDArray[np.uint16], NDArray[np.float32]]] = []
        self.y_band_t: list[tuple[NDArray[np.uint16], NDArray[np.float32]]] = []
        self._n_x, self._n_y = n_x, n_y
        self.state_cost = np.empty((n_t, n_k * n_xy), np.float32)
        # the forbidden (unsafe) controls, one bit per (state, speed): unpacked per slice
        self._n_states = n_k * n_xy
        self.forbidden_bits = (
            np.empty((n_t, grid.n_v, -(-self._n_states // 8)), np.uint8)
            if params.forbid_unsafe
            else None
        )
        for chunk in build_chunks(scenario, grid, params, refs, slice(start, stop)):
            a, b = chunk.start, chunk.stop
            self.heading[a:b] = chunk.heading_spread
            self.x_band += [_to_band(chunk.x_spread[i]) for i in range(b - a)]
            self.y_band_t += [_to_band(chunk.y_spread_t[i]) for i in range(b - a)]
            self.state_cost[a:b] = chunk.state_cost
            self.control_cost = chunk.control_cost
            if self.forbidden_bits is not None:
                self.forbidden_bits[a:b] = np.packbits(chunk.forbidden, axis=-1)
        self.values = np.zeros((n_t, n_k * n_xy), np.float32)
        self.actions = np.zeros((n_t, n_k * n_xy), np.int16)
        self.build_time = time.perf_counter() - t0

    def _data(self, t: int) -> SliceData:
        return SliceData(
            heading=self.heading[t],
            first=self.start,
            x_spread=_from_band(*self.x_band[t], self._n_x),
            y_spread_t=_from_band(*self.y_band_t[t], self._n_y),
            state_cost=self.state_cost[t],
            control_cost=self.control_cost,
            forbidden=None
            if self.forbidden_bits is None
            else np.unpackbits(self.forbidden_bits[t], axis=-1, count=self._n_states).view(bool),
        )

    def info(self) -> dict[str, float]:
        """Seconds to build, bytes held, and the process's peak RSS in MB so far."""
        arrays = [self.heading, self.state_cost, self.values]
        arrays += [a for band in (*self.x_band, *self.y_band_t) for a in band]
        arrays += [self.actions]
        arrays += [] if self.forbidden_bits is None else [self.forbidden_bits]
        return {
            "build_time": self.build_time,
            "nbytes": float(sum(a.nbytes for a in arrays)),
            "peak_rss_mb": _peak_rss_mb(),
        }

    def part(self, t: int) -> NDArray[np.float32]:
        """This block's values of slice ``t``."""
        return self.values[t]

    def greedy(self, t: int, *next_parts: NDArray[np.float32]) -> NDArray[np.float32]:
        """Greedy backup of the block's part of slice ``t``; returns the new part."""
        v_next = np.concatenate(next_parts)
        self.values[t], self.actions[t] = greedy_backup(self._data(t), v_next, self.gamma)
        return self.values[t]

    def policy(self, t: int, *next_parts: NDArray[np.float32]) -> NDArray[np.float32]:
        """Backup of the current greedy controls of the block's part of slice ``t``."""
        v_next = np.concatenate(next_parts)
        data = self._data(t)
        self.values[t] = policy_backup(data, self.actions[t], v_next, self.gamma)
        return self.values[t]

    def residual(self, *first_parts: NDArray[np.float32]) -> tuple[float, float]:
        """``max |T V - V|`` of the block's part of the last slice, and its ``max |V|``."""
        check, _ = greedy_backup(self._data(-1), np.concatenate(first_parts), self.gamma)
        return float(np.abs(check - self.values[-1]).max()), float(np.abs(self.values).max())

    def solution(self) -> tuple[NDArray[np.float32], NDArray[np.int16]]:
        """The block's values and greedy controls, each (n_t, n_k * n_x * n_y)."""
        return self.values, self.actions


class RayEngine:
    """The :class:`gpi.sweeps.Engine` over Ray actors holding :class:`HeadingBlock` s.

    Parameters
    ----------
    actors : list
        Handles whose methods are called as ``actor.method.remote(*args)``.
    n_t : int
        Time slices.
    get : callable
        Resolves what ``remote`` returned (``ray.get``; the identity for objects called
        directly, which is how the tests run the schedule without Ray).
    """

    def __init__(self, actors: list[Any], n_t: int, get: Any) -> None:
        self.actors = actors
        self.n_t = n_t
        self._get = get
        self._first = [a.part.remote(0) for a in actors]

    def _sweep(self, method: str) -> list[Any]:
        parts = self._first
        for t in range(self.n_t - 1, -1, -1):
            parts = [getattr(a, method).remote(t, *parts) for a in self.actors]
        self._first = parts
        return parts

    def greedy_sweep(self) -> None:
        self._sweep("greedy")

    def policy_sweep(self) -> None:
        self._get(self._sweep("policy"))  # wait, so that the sweep's time is its own

    def residual(self) -> tuple[float, float]:
        out = self._get([a.residual.remote(*self._first) for a in self.actors])
        return max(d for d, _ in out), max(s for _, s in out)

    def solution(self) -> tuple[NDArray[np.float32], NDArray[np.int16]]:
        parts = self._get([a.solution.remote() for a in self.actors])
        n_t = self.n_t
        values = np.concatenate([v.reshape(n_t, -1) for v, _ in parts], axis=1)
        actions = np.concatenate([a.reshape(n_t, -1) for _, a in parts], axis=1)
        return values, actions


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
) -> Policy:
    """GPI with every slice's headings split over ``workers`` Ray actors (see the module doc).

    The actors need one CPU each; ``workers`` is capped at the grid's ``n_theta``.

    Returns
    -------
    Policy
        With ``policy.result.backend == "ray"``, ``result.workers`` the actors and
        ``result.worker_peak_rss_mb`` their peak memory; the values, greedy controls
        and residuals are bit for bit the single-process solve's.

    Raises
    ------
    ValueError
        If ``workers`` exceeds the CPUs of the Ray cluster (the actors could not all start).
    """
    n_t = check_scenario(scenario)
    workers = check_int("workers", workers, 1)
    ray = init_ray("backend='ray'")
    cpus = int(ray.cluster_resources().get("CPU", 0))
    ranges = split_headings(grid.n_theta, workers)
    if len(ranges) > cpus:
        raise ValueError(
            f"workers must be <= the {cpus} CPUs of the Ray cluster (one per actor), got {workers}"
        )
    remote = ray.remote(num_cpus=1, scheduling_strategy="SPREAD")(HeadingBlock)
    t0 = time.perf_counter()
    actors = [remote.remote(scenario, grid, params, a, b) for a, b in ranges]
    try:
        ray.get([a.info.remote() for a in actors])
        build_time = time.perf_counter() - t0
        t_solve = time.perf_counter()
        engine = RayEngine(actors, n_t, ray.get)
        info = iterate(
            engine,
            tol=tol,
            max_iters=max_iters,
            eval_sweeps=eval_sweeps,
            progress=progress,
            desc="gpi[ray]",
        )
        values, actions = engine.solution()
        solve_time = time.perf_counter() - t_solve
        memory = [i["peak_rss_mb"] for i in ray.get([a.info.remote() for a in actors])]
    finally:
        for actor in actors:
            ray.kill(actor)
    result = SolveResult.from_info(
        info,
        build_time=build_time,
        solve_time=solve_time,
        n_states=n_t * grid.states_per_slice,
        n_controls=grid.n_controls,
        tol=tol,
        eval_sweeps=eval_sweeps,
        backend="ray",
        workers=len(actors),
        worker_peak_rss_mb=memory,
    )
    return Policy(scenario, grid, params, values, actions, result=result)
