"""The Bellman backups of one time slice, shared by the solvers.

A slice's value ``V_t`` depends only on the next slice's ``V_{t+1}`` (cyclic time), so each
backup takes the next slice's values and returns this slice's. Everything is vectorised
over the slice's states and controls; the solvers loop over slices only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

__all__ = ["SliceData", "greedy_backup", "policy_backup", "policy_matrix"]


@dataclass(eq=False)
class SliceData:
    """What a backup of slice t needs.

    Attributes
    ----------
    position : csr_array, shape (n_v * N, N)
        The position factors ``D[t, v]`` stacked over v.
    heading : ndarray of float32, shape (n_w, n_theta, n_theta)
        The heading factors ``H[t, w]``, dense (they are tiny).
    state_cost : ndarray of float32, shape (N,)
    control_cost : ndarray of float32, shape (n_v, n_w)
    forbidden : ndarray of bool, shape (n_v, N), or None
    """

    position: sp.csr_array
    heading: NDArray[np.float32]
    state_cost: NDArray[np.float32]
    control_cost: NDArray[np.float32]
    forbidden: NDArray[np.bool_] | None


def _heading_applied(data: SliceData, v_next: NDArray[np.float32]) -> NDArray[np.float32]:
    """``(kron(H[t, w], I) V_{t+1})`` for every w, shape (N, n_w), C-contiguous."""
    n_w, n_th, _ = data.heading.shape
    n = v_next.size
    w = data.heading.reshape(n_w * n_th, n_th) @ v_next.reshape(n_th, n // n_th)
    return np.ascontiguousarray(w.reshape(n_w, n).T)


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
    values : ndarray of float32, shape (N,)
    actions : ndarray of int16, shape (N,)
        Greedy control index ``iv * n_w + iw`` per state.
    """
    n_v, n_w = data.control_cost.shape
    n = v_next.size
    q = data.position @ _heading_applied(data, v_next)  # (n_v * N, n_w)
    q = q.reshape(n_v, n, n_w)
    q *= np.float32(gamma)
    q += data.control_cost[:, None, :]
    if data.forbidden is not None:
        q[data.forbidden] = np.inf
    flat = q.transpose(1, 0, 2).reshape(n, n_v * n_w)
    actions = flat.argmin(axis=1)
    values = data.state_cost + flat[np.arange(n), actions]
    return values.astype(np.float32, copy=False), actions.astype(np.int16)


def policy_matrix(
    data: SliceData, actions: NDArray[np.integer]
) -> tuple[sp.csr_array, NDArray[np.float32]]:
    """The transition rows of a fixed policy, against the heading-applied next values.

    Returns
    -------
    matrix : csr_array, shape (N, N * n_w)
        Row s holds ``D[t, v_s]``'s row s, its columns ``c`` moved to ``c * n_w + w_s``, so
        that ``matrix @ W.ravel()`` with ``W`` from the heading step gives
        ``E[V_{t+1} | s, u_s]``.
    cost : ndarray of float32, shape (N,)
        ``l(s, u_s)``.
    """
    n_w = data.control_cost.shape[1]
    pos = data.position
    n = pos.shape[1]
    iv, iw = np.divmod(actions.astype(np.int64), n_w)
    rows = iv * n + np.arange(n)
    starts = pos.indptr[rows].astype(np.int64)
    counts = pos.indptr[rows + 1].astype(np.int64) - starts
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    seg = np.repeat(np.arange(n), counts)
    src = np.arange(indptr[-1]) - indptr[seg] + starts[seg]
    cols = pos.indices[src].astype(np.int64) * n_w + iw[seg]
    idx = np.int32 if n * n_w < 2**31 and indptr[-1] < 2**31 else np.int64
    matrix = sp.csr_array((pos.data[src], cols.astype(idx), indptr.astype(idx)), shape=(n, n * n_w))
    matrix.has_sorted_indices = True
    cost = data.state_cost + data.control_cost[iv, iw]
    return matrix, cost.astype(np.float32)


def policy_backup(
    data: SliceData,
    matrix: sp.csr_array,
    cost: NDArray[np.float32],
    v_next: NDArray[np.float32],
    gamma: float,
) -> NDArray[np.float32]:
    """One backup of a fixed policy: ``V_t = l(., u) + gamma E[V_{t+1} | ., u]``.

    ``matrix`` and ``cost`` come from :func:`policy_matrix`.
    """
    w = _heading_applied(data, v_next)
    return (cost + np.float32(gamma) * (matrix @ w.ravel())).astype(np.float32, copy=False)
