"""Linearisation of the unicycle about a nominal trajectory, and the obstacles' half-spaces.

What one SQP iteration of :class:`mpc.CEC` is built from: the affine model of the Euler
step (:func:`linearize`), the tangent half-spaces that keep a predicted position out of
each circular obstacle (:func:`halfspaces`) and the reference headings unwrapped along the
horizon (:func:`unwrap_headings`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.model import jacobian_control, jacobian_state

__all__ = ["halfspaces", "linearize", "unwrap_headings"]


#: A nominal position closer than this (m) to an obstacle's centre has no direction from
#: it; :func:`halfspaces` then uses the fallback direction.
_ON_CENTRE = 1e-9


def linearize(
    states: ArrayLike, controls: ArrayLike, dt: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Linearise the Euler unicycle about nominal states and controls.

    ``step(x, u) ≈ A x + B u + c`` near (x̄, ū), with the heading left unwrapped, so the
    affine model is exact in u for a fixed x̄ and first-order accurate in x.

    Parameters
    ----------
    states : array_like, shape (N, 3)
        Nominal states x̄_t.
    controls : array_like, shape (N, 2)
        Nominal controls ū_t.
    dt : float
        Time step.

    Returns
    -------
    A : ndarray, shape (N, 3, 3)
    B : ndarray, shape (N, 3, 2)
    c : ndarray, shape (N, 3)
        ``c_t = f(x̄_t, ū_t) − A_t x̄_t − B_t ū_t`` with f the unwrapped Euler step.
    """
    states = np.asarray(states, dtype=float)
    controls = np.asarray(controls, dtype=float)
    A = jacobian_state(states, controls, dt)
    B = jacobian_control(states, controls, dt)
    # f(x̄, ū) − A x̄ − B ū, worked out: only the heading column of A contributes.
    theta, v = states[:, 2], controls[:, 0]
    c = np.zeros((len(states), 3))
    c[:, 0] = dt * v * np.sin(theta) * theta
    c[:, 1] = -dt * v * np.cos(theta) * theta
    return A, B, c


def halfspaces(
    positions: ArrayLike, obstacles: ArrayLike, fallback: ArrayLike | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Tangent half-spaces that keep a position out of circular obstacles.

    For obstacle j (centre c_j, radius r_j) and nominal position p̄_t the half-space is
    ``n_tjᵀ p >= n_tjᵀ c_j + r_j`` with ``n_tj = (p̄_t − c_j) / ‖p̄_t − c_j‖``: it contains
    no point of the disc, and its boundary touches the circle at the point nearest p̄_t.

    Parameters
    ----------
    positions : array_like, shape (N, 2)
        Nominal positions p̄_t.
    obstacles : array_like, shape (n, 3) or (N, n, 3)
        Circles (x, y, radius); with a leading axis, the circles at each position's step
        (moving obstacles: row t is where they are when p̄_t is reached).
    fallback : array_like, shape (2,), optional
        A position whose direction from the centre is used where p̄_t sits on a centre
        (the direction is then undefined); the x axis if it sits there too.

    Returns
    -------
    normals : ndarray, shape (N, n, 2)
        Unit normals n_tj.
    offsets : ndarray, shape (N, n)
        ``n_tjᵀ c_j + r_j``; add the margin to get the row's lower bound.
    """
    positions = np.asarray(positions, dtype=float)
    obstacles = np.asarray(obstacles, dtype=float)
    centers, radii = obstacles[..., :2], obstacles[..., 2]
    diff = positions[:, None, :] - (centers[None, :, :] if centers.ndim == 2 else centers)
    dist = np.hypot(diff[..., 0], diff[..., 1])
    degenerate = dist < _ON_CENTRE
    if degenerate.any():
        direction = np.broadcast_to(np.array([1.0, 0.0]), centers.shape).copy()
        if fallback is not None:
            alt = np.asarray(fallback, dtype=float) - centers
            alt_norm = np.linalg.norm(alt, axis=-1)
            ok = alt_norm >= _ON_CENTRE
            direction[ok] = alt[ok] / alt_norm[ok, None]
        diff = np.where(degenerate[..., None], np.broadcast_to(direction, diff.shape), diff)
        dist = np.where(degenerate, 1.0, dist)
    normals = diff / dist[..., None]
    offsets = normals[..., 0] * centers[..., 0] + normals[..., 1] * centers[..., 1] + radii
    return normals, offsets


def unwrap_headings(heading: float, angles: ArrayLike) -> NDArray[np.float64]:
    """Unwrap ``angles`` along the horizon, the first within π of ``heading``.

    Each angle is moved by a multiple of 2π to lie within π of its predecessor, the first
    one's predecessor being ``heading`` (the measured heading, itself unwrapped or not).
    """
    angles = np.asarray(angles, dtype=float)
    steps = np.empty_like(angles)
    steps[0] = angles[0] - heading
    np.subtract(angles[1:], angles[:-1], out=steps[1:])
    steps = (steps + np.pi) % (2.0 * np.pi) - np.pi
    return heading + np.cumsum(steps)
