"""The Bellman backups of one time slice and the GPI loop over sweeps, shared by the solvers.

A slice's value ``V_t`` depends only on the next slice's ``V_{t+1}`` (cyclic time), so each
backup takes the next slice's values and returns this slice's. A backup never materialises
a transition matrix: with the separable spreads of :mod:`gpi.mdp` the expected next value of
every state and control is

    E[V_{t+1} | (k, i, j), (v, w)] = (X[k, v] W[w, k] Y[k, v]^T)[i, j],
    W[w, k] = sum_k' H[w][k, k'] V_{t+1}[k'],

batched small matrix products (numpy ``matmul`` on stacked arrays) over all headings and
controls at once. The workspace is one slice's states times its controls. A backup may
cover only a range of headings k of the slice (the rows of ``SliceData``), which is how
:mod:`gpi.distributed` splits a slice over actors. The heading mix ``W`` is then still
computed for all the slice's headings and cut to the range: BLAS rounds a row of a
product differently with the number of rows multiplied (on ``Grid.small()`` a 6-row
product differed from the 12-row one in the last bits), so only the same product as the
single-process backup gives the same bits.

:func:`iterate` is the GPI loop itself, written once: it drives an :class:`Engine` (the
in-process :class:`LocalEngine`, or the Ray engine of :mod:`gpi.distributed`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "Engine",
    "LocalEngine",
    "SliceData",
    "expected_next",
    "greedy_backup",
    "iterate",
    "policy_backup",
]


@dataclass(eq=False)
class SliceData:
    """What a backup of the headings ``first .. first + n_k - 1`` of slice t needs.

    Attributes
    ----------
    heading : ndarray of float32, shape (n_w, n_theta, n_theta)
        The heading spreads ``H[t, w]``, all rows (whatever the range: the backup mixes
        every heading and keeps its range, so that its bits are the single-process
        backup's; see the module doc).
    x_spread : ndarray of float32, shape (n_k, n_v, n_x, n_x)
        ``X[t, k, v]`` for the headings of the range.
    y_spread_t : ndarray of float32, shape (n_k, n_v, n_y, n_y)
        The transposes ``Y[t, k, v]^T`` (so that the products take contiguous operands).
    state_cost : ndarray of float32, shape (n_k * n_x * n_y,)
    control_cost : ndarray of float32, shape (n_v, n_w)
    forbidden : ndarray of bool, shape (n_v, n_k * n_x * n_y), or None
    first : int
        The first heading node of the range (0: the range starts at the slice's first
        heading); ``n_k`` is ``x_spread.shape[0]``.
    """

    heading: NDArray[np.float32]
    x_spread: NDArray[np.float32]
    y_spread_t: NDArray[np.float32]
    state_cost: NDArray[np.float32]
    control_cost: NDArray[np.float32]
    forbidden: NDArray[np.bool_] | None
    first: int = 0

    @property
    def n_states(self) -> int:
        """States covered by this data (``n_k * n_x * n_y``)."""
        return self.state_cost.size


def expected_next(
    data: SliceData, v_next: NDArray[np.float32], scale: float = 1.0
) -> NDArray[np.float32]:
    """``scale * E[V_{t+1} | s, u]`` for the states of ``data`` and every control.

    Every product is a stack of small matrix products: ``H[w]`` (n_theta x n_theta, all
    rows, of which the range ``data.first .. + n_k`` is kept) against each
    ``V[:, i', :]`` (n_theta x n_y), then each slab ``W[k, w]`` (n_x x n_y) against
    ``Y[k, v]^T`` and ``X[k, v]`` against the result. Each is far below OpenBLAS's
    threading threshold (m n k <= 262144, so up to about 60 nodes per axis), so a backup
    runs on one core whatever the BLAS settings: threaded BLAS on such small products
    spins and, on a loaded machine, ran many times slower. Parallelism comes from
    processes instead (:mod:`gpi.distributed`).

    Parameters
    ----------
    data : SliceData
    v_next : ndarray of float32, shape (N,) or (n_theta, n_x, n_y)
        The next slice's values, all headings.
    scale : float
        A factor applied to ``v_next`` first (the discount).

    Returns
    -------
    ndarray of float32, shape (n_k, n_v, n_w, n_x * n_y)
        Indexed ``[k, iv, iw, i * n_y + j]``.
    """
    n_w, n_th = data.heading.shape[:2]
    n_k, n_v, n_x = data.x_spread.shape[:3]
    n_y = data.y_spread_t.shape[-1]
    k0 = data.first
    v = v_next.reshape(n_th, n_x, n_y).transpose(1, 0, 2)  # (i', k', j')
    if scale != 1.0:
        v = v * np.float32(scale)
    # W[i', w, k, j'] = sum_k' H[w][k, k'] V[k', i', j'], over all rows k, then the range
    w = np.matmul(data.heading[None], v[:, None])  # (i', w, k, j')
    w = np.ascontiguousarray(w.transpose(2, 1, 0, 3)[k0 : k0 + n_k])  # (k, w, i', j')
    u = np.matmul(w[:, None], data.y_spread_t[:, :, None])  # (k, v, w, i', j)
    q = np.matmul(data.x_spread[:, :, None], u)  # (k, v, w, i, j)
    return q.reshape(n_k, n_v, n_w, n_x * n_y)


def greedy_backup(
    data: SliceData, v_next: NDArray[np.float32], gamma: float
) -> tuple[NDArray[np.float32], NDArray[np.int16]]:
    """One optimal Bellman backup: ``V_t = min_u l(., u) + gamma E[V_{t+1}]``.

    Parameters
    ----------
    data : SliceData
    v_next : ndarray of float32, shape (N,)
        The next slice's values.
    gamma : float
        Discount.

    Returns
    -------
    values : ndarray of float32, shape (n_k * n_x * n_y,)
    actions : ndarray of int16, shape (n_k * n_x * n_y,)
        Greedy control index ``iv * n_w + iw`` per state (the lowest index among ties).
    """
    n_v, n_w = data.control_cost.shape
    q = expected_next(data, v_next, gamma)  # (k, v, w, xy)
    n_k, n_xy = q.shape[0], q.shape[-1]
    q += data.control_cost[None, :, :, None]
    if data.forbidden is not None:
        mask = data.forbidden.reshape(n_v, n_k, 1, n_xy).transpose(1, 0, 2, 3)
        np.copyto(q, np.float32(np.inf), where=mask)
    q = q.reshape(n_k, n_v * n_w, n_xy)
    actions = q.argmin(axis=1)[:, None]  # (k, 1, xy), the first minimum
    values = np.take_along_axis(q, actions, axis=1).ravel() + data.state_cost
    return values.astype(np.float32, copy=False), actions.ravel().astype(np.int16)


def policy_backup(
    data: SliceData,
    actions: NDArray[np.integer],
    v_next: NDArray[np.float32],
    gamma: float,
) -> NDArray[np.float32]:
    """One backup of a fixed policy: ``V_t = l(., u) + gamma E[V_{t+1} | ., u]``.

    ``actions`` holds the control index of each state of ``data``. It evaluates the
    expectation of every control (the same products as a greedy backup) and keeps the
    policy's, so an evaluation sweep saves only the minimisation.
    """
    n_v, n_w = data.control_cost.shape
    q = expected_next(data, v_next, gamma)
    n_k, n_xy = q.shape[0], q.shape[-1]
    a = actions.astype(np.intp).reshape(n_k, 1, n_xy)
    expected = np.take_along_axis(q.reshape(n_k, n_v * n_w, n_xy), a, axis=1).ravel()
    cost = data.state_cost + data.control_cost.ravel()[a.ravel()]
    return (cost + expected).astype(np.float32, copy=False)


class Engine(Protocol):
    """What :func:`iterate` drives: the values and greedy controls of all the slices."""

    def greedy_sweep(self) -> None:
        """Greedy backups of every slice, backward from the last (Gauss-Seidel)."""

    def policy_sweep(self) -> None:
        """Backups of the current greedy controls, backward from the last slice."""

    def residual(self) -> tuple[float, float]:
        """``max |T V - V|`` of the last slice and ``max |V|`` over all slices."""

    def solution(self) -> tuple[NDArray[np.float32], NDArray[np.int16]]:
        """Values and greedy controls, each shape (n_t, N)."""


class LocalEngine:
    """All the slices in this process (the engine of :func:`gpi.solve_mdp`).

    Parameters
    ----------
    slices : sequence of SliceData
        One per time slice, covering all headings; slice t leads to ``(t + 1) % n_t``.
    gamma : float
    values : ndarray, shape (n_t, N), optional
        Initial values (zeros by default).
    """

    def __init__(
        self,
        slices: Sequence[SliceData],
        gamma: float,
        values: NDArray[np.float32] | None = None,
    ) -> None:
        self.slices = list(slices)
        self.gamma = gamma
        n_t, n = len(self.slices), self.slices[0].n_states
        if values is None:
            self.values = np.zeros((n_t, n), np.float32)
        else:
            self.values = np.array(values, dtype=np.float32).reshape(n_t, n)
        self.actions = np.zeros((n_t, n), np.int16)

    def greedy_sweep(self) -> None:
        v, n_t = self.values, len(self.slices)
        for t in range(n_t - 1, -1, -1):
            v[t], self.actions[t] = greedy_backup(self.slices[t], v[(t + 1) % n_t], self.gamma)

    def policy_sweep(self) -> None:
        v, n_t = self.values, len(self.slices)
        for t in range(n_t - 1, -1, -1):
            v[t] = policy_backup(self.slices[t], self.actions[t], v[(t + 1) % n_t], self.gamma)

    def residual(self) -> tuple[float, float]:
        check, _ = greedy_backup(self.slices[-1], self.values[0], self.gamma)
        return float(np.abs(check - self.values[-1]).max()), float(np.abs(self.values).max())

    def solution(self) -> tuple[NDArray[np.float32], NDArray[np.int16]]:
        return self.values, self.actions


def iterate(
    engine: Engine,
    *,
    tol: float,
    max_iters: int,
    eval_sweeps: int,
    progress: bool = False,
    desc: str = "gpi",
    callback: Callable[[int, float], None] | None = None,
) -> dict:
    """Generalized policy iteration over cyclic slices: the one loop of every backend.

    Each iteration is a greedy backward sweep, the exact relative Bellman residual
    ``max |T V - V| / max |V|`` (after a greedy backward sweep only the last slice can
    violate the Bellman equation, so one extra backup gives it), then ``eval_sweeps - 1``
    backward sweeps of the fixed greedy policy unless the residual is <= ``tol``.

    Parameters
    ----------
    engine : Engine
    tol, max_iters, eval_sweeps
        See :func:`gpi.solve`.
    progress : bool
        Show a tqdm bar with the residual.
    desc : str
        The bar's label.
    callback : callable, optional
        ``callback(iteration, residual)`` after each iteration.

    Returns
    -------
    dict
        ``nit, nsweeps, residuals, sweep_times, success``.
    """
    residuals: list[float] = []
    sweep_times: list[float] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=max_iters, desc=desc, unit="it", leave=False)
    success = False
    nit = 0
    try:
        for it in range(max_iters):
            nit = it + 1
            t0 = time.perf_counter()
            engine.greedy_sweep()
            diff, scale = engine.residual()
            residual = diff / max(scale, float(np.finfo(np.float32).tiny))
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
            for _ in range(eval_sweeps - 1):
                t0 = time.perf_counter()
                engine.policy_sweep()
                sweep_times.append(time.perf_counter() - t0)
    finally:
        if bar is not None:
            bar.close()
    return {
        "nit": nit,
        "nsweeps": len(sweep_times),
        "residuals": residuals,
        "sweep_times": sweep_times,
        "success": success,
    }
