"""The differential-drive (unicycle) model of the seed document, Euler-discretised.

    x_{k+1} = x_k + dt * [cos(theta_k) v_k, sin(theta_k) v_k, omega_k] + w_k

Every function is vectorised over leading batch axes: ``x`` has shape (..., 3) and
``u`` shape (..., 2), broadcast against each other.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.validation import WrongTypeError, check_number, float_array

__all__ = [
    "euler_states",
    "jacobian_control",
    "jacobian_state",
    "jacobians",
    "rollout",
    "step",
    "wrap_angle",
]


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
    a = float_array(angle, copy=False)
    if a is None:
        raise WrongTypeError(f"angle must be numbers (radians), got {angle!r}")
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _finite(name: str, value: ArrayLike, size: int) -> NDArray[np.float64]:
    arr = float_array(value, copy=False)
    if arr is None:
        message = f"{name} must be a float array of shape (..., {size}), got {value!r}"
        raise WrongTypeError(message)
    if arr.shape[-1:] != (size,):
        raise ValueError(f"{name} must have shape (..., {size}), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        bad = arr[~np.isfinite(arr).all(axis=-1)] if arr.ndim > 1 else arr
        raise ValueError(f"{name} must be finite, got {bad[:3].tolist()} (first non-finite)")
    return arr


def _split(
    x: ArrayLike, u: ArrayLike, dt: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    x = _finite("x", x, 3)
    u = _finite("u", u, 2)
    try:
        np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
    except ValueError:
        raise ValueError(
            f"x and u batch shapes must broadcast, got x {x.shape} and u {u.shape}"
        ) from None
    return x, u, check_number("dt", dt, 0.0, low_open=True)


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

    Raises
    ------
    ValueError
        If ``x``, ``u`` or ``noise`` have the wrong last axis, are not numbers or are not
        finite, or ``dt`` is not a finite number > 0; the message names which.
    """
    x, u, dt = _split(x, u, dt)
    theta = x[..., 2]
    v = u[..., 0]
    delta = np.stack([np.cos(theta) * v, np.sin(theta) * v, u[..., 1]], axis=-1)
    nxt = x + dt * delta
    if noise is not None:
        noise = _finite("noise", noise, 3)
        try:
            nxt = nxt + noise
        except ValueError:
            raise ValueError(
                f"noise shape {noise.shape} must broadcast against the states {nxt.shape}"
            ) from None
    nxt[..., 2] = wrap_angle(nxt[..., 2])
    return nxt


def jacobians(
    x: ArrayLike, u: ArrayLike, dt: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The Jacobians of :func:`step` with respect to the state and the control.

    Parameters
    ----------
    x, u, dt
        As for :func:`step` (checked alike).

    Returns
    -------
    A : ndarray, shape (..., 3, 3)
        ``d step / d x`` at (x, u).
    B : ndarray, shape (..., 3, 2)
        ``d step / d u`` at (x, u).
    """
    x, u, dt = _split(x, u, dt)
    batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
    theta = np.broadcast_to(x[..., 2], batch)
    v = np.broadcast_to(u[..., 0], batch)
    cos, sin = np.cos(theta), np.sin(theta)
    jac_x = np.zeros((*batch, 3, 3))
    jac_x[..., 0, 0] = 1.0
    jac_x[..., 1, 1] = 1.0
    jac_x[..., 2, 2] = 1.0
    jac_x[..., 0, 2] = -dt * sin * v
    jac_x[..., 1, 2] = dt * cos * v
    jac_u = np.zeros((*batch, 3, 2))
    jac_u[..., 0, 0] = dt * cos
    jac_u[..., 1, 0] = dt * sin
    jac_u[..., 2, 1] = dt
    return jac_x, jac_u


def jacobian_state(x: ArrayLike, u: ArrayLike, dt: float) -> NDArray[np.float64]:
    """``d step / d x`` at (x, u), shape (..., 3, 3): the first of :func:`jacobians`."""
    return jacobians(x, u, dt)[0]


def jacobian_control(x: ArrayLike, u: ArrayLike, dt: float) -> NDArray[np.float64]:
    """``d step / d u`` at (x, u), shape (..., 3, 2): the second of :func:`jacobians`."""
    return jacobians(x, u, dt)[1]


def rollout(x: ArrayLike, controls: ArrayLike, dt: float) -> NDArray[np.float64]:
    """The noise-free states after each control of a sequence: the one rollout of the toolkit.

    Parameters
    ----------
    x : array_like, shape (3,) or (..., 3)
        The start state(s), broadcast against the leading axes of ``controls``.
    controls : array_like, shape (..., H, 2)
        Control sequences of H >= 1 steps.
    dt : float
        Time step in seconds, > 0.

    Returns
    -------
    ndarray, shape (..., H, 3)
        ``x_1 .. x_H`` of the Euler model (headings not wrapped): :func:`euler_states`
        without its first row, after checking the arguments.
    """
    dt = check_number("dt", dt, 0.0, low_open=True)
    x = _finite("x", x, 3)
    u = _finite("controls", controls, 2)
    if u.ndim < 2 or u.shape[-2] < 1:
        raise ValueError(f"controls must have shape (..., H, 2) with H >= 1, got {u.shape}")
    return euler_states(x, u, dt)[..., 1:, :]


def euler_states(
    x: NDArray[np.float64], controls: NDArray[np.float64], dt: float
) -> NDArray[np.float64]:
    """States x_0, x_1 ... x_H of the Euler model under ``controls``, headings unwrapped.

    The kernel of :func:`rollout` without its argument checks, for the controllers' hot
    paths (a few microseconds a call): ``x`` float (..., 3), ``controls`` float
    (..., H, 2), ``dt`` > 0, all trusted. Computed with cumulative sums (the heading before
    step t is θ_0 + dt Σ_{s<t} ω_s, the positions then too), which is :func:`step` applied
    H times up to rounding and the heading's wrapping.

    Returns
    -------
    ndarray, shape (..., H + 1, 3)
        ``x`` broadcast against the leading axes of ``controls``, then x_1 ... x_H.
    """
    n = controls.shape[-2]
    out = np.empty(np.broadcast_shapes((*controls.shape[:-2], n + 1, 3), (*x.shape[:-1], 1, 3)))
    out[..., 0, :] = x
    # np.add.accumulate is np.cumsum without its wrapper's few microseconds (a hot path)
    out[..., 1:, 2] = x[..., 2, None] + dt * np.add.accumulate(controls[..., 1], axis=-1)
    theta = out[..., :n, 2]
    v = controls[..., 0]
    out[..., 1:, 0] = x[..., 0, None] + dt * np.add.accumulate(v * np.cos(theta), axis=-1)
    out[..., 1:, 1] = x[..., 1, None] + dt * np.add.accumulate(v * np.sin(theta), axis=-1)
    return out
