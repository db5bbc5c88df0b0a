"""The differential-drive (unicycle) model of the seed document, Euler-discretised.

    x_{k+1} = x_k + dt * [cos(theta_k) v_k, sin(theta_k) v_k, omega_k] + w_k

Every function is vectorised over leading batch axes: ``x`` has shape (..., 3) and
``u`` shape (..., 2), broadcast against each other.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["jacobian_control", "jacobian_state", "step", "wrap_angle"]


def wrap_angle(angle: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles to [-pi, pi).

    Parameters
    ----------
    angle : array_like
        Angles in radians, any shape.

    Returns
    -------
    ndarray
        ``angle`` shifted by a multiple of 2 pi into [-pi, pi).
    """
    a = np.asarray(angle, dtype=float)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _split(x: ArrayLike, u: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    if x.shape[-1:] != (3,):
        raise ValueError(f"x must have shape (..., 3), got shape {x.shape}")
    if u.shape[-1:] != (2,):
        raise ValueError(f"u must have shape (..., 2), got shape {u.shape}")
    return x, u


def step(
    x: ArrayLike,
    u: ArrayLike,
    dt: float,
    noise: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Advance the unicycle one Euler step.

    Parameters
    ----------
    x : array_like, shape (..., 3)
        States (px, py, theta).
    u : array_like, shape (..., 2)
        Controls (v, omega).
    dt : float
        Time step in seconds, > 0.
    noise : array_like, shape (..., 3), optional
        Additive motion noise ``w_k`` (a sample, not a standard deviation).

    Returns
    -------
    ndarray, shape broadcast(x, u)[:-1] + (3,)
        Next states, heading wrapped to [-pi, pi).
    """
    x, u = _split(x, u)
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt!r}")
    theta = x[..., 2]
    v = u[..., 0]
    delta = np.stack([np.cos(theta) * v, np.sin(theta) * v, u[..., 1]], axis=-1)
    nxt = x + dt * delta
    if noise is not None:
        nxt = nxt + np.asarray(noise, dtype=float)
    nxt[..., 2] = wrap_angle(nxt[..., 2])
    return nxt


def jacobian_state(x: ArrayLike, u: ArrayLike, dt: float) -> NDArray[np.float64]:
    """Jacobian of :func:`step` with respect to the state.

    Returns
    -------
    ndarray, shape (..., 3, 3)
        ``d step / d x`` at (x, u).
    """
    x, u = _split(x, u)
    batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
    theta = np.broadcast_to(x[..., 2], batch)
    v = np.broadcast_to(u[..., 0], batch)
    jac = np.zeros((*batch, 3, 3))
    jac[..., 0, 0] = 1.0
    jac[..., 1, 1] = 1.0
    jac[..., 2, 2] = 1.0
    jac[..., 0, 2] = -dt * np.sin(theta) * v
    jac[..., 1, 2] = dt * np.cos(theta) * v
    return jac


def jacobian_control(x: ArrayLike, u: ArrayLike, dt: float) -> NDArray[np.float64]:
    """Jacobian of :func:`step` with respect to the control.

    Returns
    -------
    ndarray, shape (..., 3, 2)
        ``d step / d u`` at (x, u).
    """
    x, u = _split(x, u)
    batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
    theta = np.broadcast_to(x[..., 2], batch)
    jac = np.zeros((*batch, 3, 2))
    jac[..., 0, 0] = dt * np.cos(theta)
    jac[..., 1, 0] = dt * np.sin(theta)
    jac[..., 2, 1] = dt
    return jac
