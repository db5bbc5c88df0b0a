"""The noise back-off: σ_t of the predicted positions, κ₁ from the risk budget, and m_t.

The one implementation, pure numpy in the shared safety package (used by :class:`mpc.CEC`
at every step and by :meth:`mpc.NLPSettings.margins`); why the defaults are what they are is
in ``docs/design/backoff-and-risk.md``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import ndtri

__all__ = ["first_backoff", "noise_margins", "position_std"]


def position_std(
    horizon: int,
    noise_std: ArrayLike,
    dt: float,
    v_max: float,
    backoff_steps: int | None = None,
) -> NDArray[np.float64]:
    """σ_t, the open-loop standard deviation of the position after t noisy steps.

    In the worst direction: t steps of the position noise plus the heading noise carried
    into position at speed ``v_max``,

        σ_t² = t σ_p² + (v_max dt σ_θ)² Σ_{s=1}^{t-1} s²,  σ_p = max(σ_x, σ_y),

    for t = 1 ... ``horizon``, with t capped at ``backoff_steps`` (None: no cap).

    Returns
    -------
    ndarray, shape (horizon,)
    """
    sx, sy, sth = (float(s) for s in np.asarray(noise_std, dtype=float))
    t = np.arange(1, horizon + 1, dtype=float)
    if backoff_steps is not None:
        t = np.minimum(t, float(backoff_steps))
    sum_sq = (t - 1) * t * (2 * t - 1) / 6.0
    return np.sqrt(t * max(sx, sy) ** 2 + (v_max * dt * sth) ** 2 * sum_sq)


def first_backoff(
    risk: float | None,
    risk_steps: int,
    max_backoff: float,
    backoff: float,
    spent: float = 0.0,
) -> float:
    """κ₁, the next step's back-off in standard deviations, after ``spent`` of the budget.

    With a run budget Δ = ``risk`` the next step may spend δ = (Δ − spent) / H,
    H = ``risk_steps``, and κ₁ = Φ⁻¹(1 − δ), at most ``max_backoff`` (also when the
    budget is spent); with ``risk=None`` it is ``backoff``. What :class:`mpc.CEC` uses at
    every step and :class:`mpc.NLPSettings` at the start of a run.
    """
    if risk is None:
        return backoff
    allowance = max(risk - spent, 0.0) / risk_steps
    if allowance <= 0.0:
        return max_backoff
    return float(min(-ndtri(allowance), max_backoff))


def noise_margins(
    horizon: int,
    noise_std: ArrayLike,
    dt: float,
    v_max: float,
    margin: float = 0.0,
    backoff: float = 0.0,
    backoff_steps: int | None = None,
    first_backoff: float | None = None,
) -> NDArray[np.float64]:
    """Obstacle and box back-off m_t for the predicted positions t = 1 ... N.

    ``m_t = margin + κ₁ σ_1 + κ √(σ_t² − σ_1²)`` with σ_t from :func:`position_std`,
    κ = ``backoff`` and κ₁ = ``first_backoff`` (``backoff`` when None). The first term is
    a floor (the solver's tolerance); the second is the risk of the next step, the only
    one executed before the plan is re-made: its position is predicted exactly, so it is
    hit with probability at most Φ(−κ₁) per obstacle or wall; the third keeps room for
    where the noise may have moved the robot by step t, so that the next steps' κ₁ σ_1
    can still be met (the plans made then stay feasible). ``backoff_steps`` caps the
    growth: the plan is re-made every step, so the uncertainty the robot meets at a
    predicted point stops growing once the controller has had time to react.

    Returns
    -------
    ndarray, shape (horizon,)
    """
    sigma = position_std(horizon, noise_std, dt, v_max, backoff_steps)
    k1 = backoff if first_backoff is None else first_backoff
    spread = np.sqrt(np.maximum(sigma**2 - sigma[0] ** 2, 0.0))
    return margin + k1 * sigma[0] + backoff * spread
