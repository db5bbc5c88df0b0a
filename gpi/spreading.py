"""Spreading a Gaussian onto the nodes of a grid axis.

The probability given to node ``j`` of an axis for a next value ``Y ~ N(mu, sigma^2)`` is
``E[lambda_j(Y)]``, with ``lambda_j`` the piecewise-linear hat basis functions of the
(possibly non-uniform) axis. They are a partition of unity, so the probabilities are
non-negative and sum to 1 for any ``sigma``; as ``sigma -> 0`` they become exactly the
linear-interpolation weights of ``mu``, and for ``sigma`` much larger than the spacing
they approach the Gaussian's mass per cell. The expectation has a closed form through

    G(a) = E[(Y - a)_+] = (mu - a) Phi((mu - a) / sigma) + sigma phi((mu - a) / sigma),

since the ramp ``clip((y - x_j) / h_j, 0, 1)`` has expectation ``S_j = (G(x_j) -
G(x_{j+1})) / h_j`` and ``lambda_0 = 1 - S_0``, ``lambda_j = S_{j-1} - S_j``,
``lambda_{n-1} = S_{n-2}``. On a bounded axis the end nodes' hats extend flat beyond the
ends (mass past an end goes to the end node); on the periodic heading axis the hats wrap.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import ndtr

from sim.validation import check_number

__all__ = ["PERIODIC_TAIL_STDS", "band", "hat_weights", "periodic_hat_weights", "truncate"]

_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)

#: Standard deviations of the Gaussian's tail kept on each side when a periodic axis is
#: unrolled into copies (the mass beyond 8 standard deviations is below 1e-15).
PERIODIC_TAIL_STDS = 8.0


def _ramp_expectations(mean: NDArray, nodes: NDArray, std: float) -> NDArray:
    """``S_j = E[clip((Y - x_j) / h_j, 0, 1)]`` for j = 0 .. n-2, shape (..., n - 1)."""
    d = mean[..., None] - nodes  # (..., n)
    if std == 0:
        g = np.maximum(d, 0.0)
    else:
        with np.errstate(over="ignore"):  # |z| -> inf for tiny std: the limits are right
            z = d / std
            g = d * ndtr(z) + std * _INV_SQRT_2PI * np.exp(-0.5 * z * z)
    h = np.diff(nodes)
    ramp = (g[..., :-1] - g[..., 1:]) / h
    return np.clip(ramp, 0.0, 1.0)


def _check_axis(nodes: ArrayLike, std: float) -> tuple[NDArray[np.float64], float]:
    nodes = np.asarray(nodes, dtype=float)
    std = check_number("std", std, 0.0)
    if nodes.ndim != 1 or nodes.size < 2 or np.any(np.diff(nodes) <= 0):
        raise ValueError(f"nodes must be a strictly increasing 1-D array of >= 2, got {nodes!r}")
    return nodes, std


def hat_weights(mean: ArrayLike, nodes: ArrayLike, std: float) -> NDArray[np.float64]:
    """Probabilities of the nodes of a bounded axis for ``Y ~ N(mean, std^2)``.

    Parameters
    ----------
    mean : array_like, shape (...)
        Means of the next value.
    nodes : array_like, shape (n,)
        Strictly increasing nodes, n >= 2.
    std : float
        Standard deviation of the noise, >= 0 (0 gives the interpolation weights).

    Returns
    -------
    ndarray, shape (..., n)
        ``E[lambda_j(Y)]``, non-negative, summing to 1 along the last axis. Mass beyond an
        end of the axis goes to the end node.
    """
    mean = np.asarray(mean, dtype=float)
    nodes, std = _check_axis(nodes, std)
    ramp = _ramp_expectations(mean, nodes, std)
    ones = np.ones((*ramp.shape[:-1], 1))
    zeros = np.zeros((*ramp.shape[:-1], 1))
    upper = np.concatenate([ones, ramp], axis=-1)
    lower = np.concatenate([ramp, zeros], axis=-1)
    return np.maximum(upper - lower, 0.0)


def periodic_hat_weights(
    mean: ArrayLike, nodes: ArrayLike, std: float, period: float = 2.0 * math.pi
) -> NDArray[np.float64]:
    """Probabilities of the nodes of a periodic axis for ``Y ~ N(mean, std^2)`` (mod period).

    Parameters
    ----------
    mean : array_like, shape (...)
        Means, any real numbers (they are wrapped).
    nodes : array_like, shape (n,)
        Strictly increasing nodes in ``[nodes[0], nodes[0] + period)``, n >= 2.
    std : float
        Standard deviation, >= 0.
    period : float
        Length of the circle.

    Returns
    -------
    ndarray, shape (..., n)
        Non-negative, summing to 1; the hats wrap around (the last node's hat reaches the
        first node at ``nodes[0] + period``).
    """
    nodes, std = _check_axis(nodes, std)
    if nodes[-1] >= nodes[0] + period:
        raise ValueError(f"nodes must span less than one period {period}, got {nodes!r}")
    n = nodes.size
    lo = nodes[0]
    mean = lo + np.mod(np.asarray(mean, dtype=float) - lo, period)
    copies = math.ceil(PERIODIC_TAIL_STDS * std / period) + 1
    offsets = period * np.arange(-copies, copies + 1)
    extended = (offsets[:, None] + nodes[None, :]).ravel()
    weights = hat_weights(mean, extended, std)
    return weights.reshape(*weights.shape[:-1], 2 * copies + 1, n).sum(axis=-2)


def _check_tol(tol: float) -> float:
    if not (0 <= tol < 0.5):
        raise ValueError(f"tol must be in [0, 0.5), got {tol!r}")
    return tol


def _truncated(weights: NDArray[np.float64], tol: float) -> NDArray[np.float64]:
    w = np.where(weights >= tol, weights, 0.0)
    w /= w.sum(axis=-1, keepdims=True)
    return w


def truncate(weights: NDArray[np.float64], tol: float = 1e-6) -> NDArray[np.float32]:
    """Drop probabilities below ``tol`` and renormalise each row, as a dense float32 array.

    The same probabilities as :func:`band` (which stores them as index and value columns).

    Parameters
    ----------
    weights : ndarray, shape (..., n)
        Rows of probabilities summing to 1.
    tol : float
        Entries below ``tol`` are set to zero before renormalising, in [0, 0.5).

    Returns
    -------
    ndarray of float32, shape (..., n)
    """
    return _truncated(weights, _check_tol(tol)).astype(np.float32)


def band(
    weights: NDArray[np.float64], tol: float = 1e-6
) -> tuple[NDArray[np.int32], NDArray[np.float32]]:
    """Drop probabilities below ``tol``, renormalise, and keep a fixed count per row.

    Parameters
    ----------
    weights, tol
        As for :func:`truncate` (the same probabilities, stored as columns).

    Returns
    -------
    index : ndarray of int32, shape (..., b)
        Sorted column indices of the kept entries of each row (``b`` is the largest kept
        count over all rows; shorter rows are padded with zero-probability columns).
    prob : ndarray of float32, shape (..., b)
        Their probabilities, each row summing to 1 (to float32 rounding).
    """
    w = _truncated(weights, _check_tol(tol))
    width = int((w > 0).sum(axis=-1).max())
    order = np.argsort(-w, axis=-1, kind="stable")[..., :width]
    order.sort(axis=-1)
    prob = np.take_along_axis(w, order, axis=-1)
    return order.astype(np.int32), prob.astype(np.float32)
