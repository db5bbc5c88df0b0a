"""The stall metric: steps at which the robot makes no progress along the reference.

A controller that dithers behind an obstacle keeps a small error for a while and then a
growing one, and never collides: its ``error_trans`` alone does not tell it from one that
tracks a little loosely. :func:`stalled_mask` flags the steps at which the robot has not
moved on along the reference for :data:`WINDOW` steps while the reference has;
:attr:`sim.Result.stalled_steps` counts them.

Definition (all distances in metres, r_j the run's reference positions j = 0 ... N, p_k
the robot's, W = :data:`WINDOW` = 20):

1. *Arc length of the reference.* σ_0 = 0, σ_j = σ_{j-1} + ‖r_j − r_{j-1}‖ over the run's
   reference sequence (laps of a loop add up; an open path that has stopped adds 0).
2. *The reference point the robot is at*, j_k, followed step by step: j_0 = 0; for
   k >= 1, j_k is the nearest to p_k of the points within :data:`REACH` = 1 m (or
   2 v_max Δ if larger) of arc length of j_{k-1}, at most :data:`MAX_INDICES` indices
   either side — the robot cannot jump along the path, nor to another branch of it —
   *unless* the nearest of the points of about the same time, r_{k-W} ... r_{k+W}, is
   more than :data:`HYSTERESIS` = 0.25 m closer to p_k: then j_k is that one (the robot
   took a shortcut and rejoined the reference near on time).
3. *Progress* π_k = max_{i <= k} min(σ_{j_i}, σ_i + :data:`LEAD`), the farthest the
   robot has got along the reference (so dithering back and forth does not count as
   progress), counted at most LEAD = 0.5 m ahead of where the reference itself was at
   that step: a point matched far ahead of the reference (the robot waiting ahead of
   it, or the nearest point carried along a loop that curves back towards a robot
   beside it, 1 m of arc a step) banks no progress that would later make a robot
   tracking on time look stalled. With LEAD <= (1 − SHARE) MIN_ADVANCE, a robot at or
   ahead of its reference's arc length (σ_{j_k} >= σ_k) is never stalled at k.
4. *Stalled step.* For k >= W, the reference advanced a_k = σ_k − σ_{k-W} and the robot
   d_k = π_k − π_{k-W} over the last W steps. Step k is stalled if a_k >=
   :data:`MIN_ADVANCE` = 1 m (the reference moved on) and d_k < :data:`SHARE` · a_k =
   a_k / 4 (the robot made less than a quarter of that progress). Steps k < W are never
   stalled.

So a robot standing still for S steps while the reference moves on is stalled for about
S − 15 steps (from 3/4 of the window on until it has driven again for a few steps); one
that tracks, lags behind, drives beside the path or cuts its corners is not
(tests). Limits: a robot that stands still for a whole lap of a loop is where it would
be on time, and is not stalled from then on; one that leaves the path by about a loop's
radius (a shortcut across it) can count a few steps as stalled while it is equally far
from every point of the path (17 for a straight crossing of a radius 2 m circle at the
reference's pace). The cost is about 5 µs a step.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "HYSTERESIS",
    "LEAD",
    "MAX_INDICES",
    "MIN_ADVANCE",
    "REACH",
    "SHARE",
    "WINDOW",
    "progress",
    "stalled_mask",
]

#: Steps over which progress is compared.
WINDOW = 20
#: The reference must have advanced at least this far (m) over the window.
MIN_ADVANCE = 1.0
#: The robot is stalled below this share of the reference's advance over the window.
SHARE = 0.25
#: Arc length (m) searched either side of the previous reference point.
REACH = 1.0
#: Indices searched at most either side of the previous reference point.
MAX_INDICES = 200
#: How much closer (m) a point of the same time must be to take it instead.
HYSTERESIS = 0.25
#: Progress counts at most this far (m) ahead of the reference's own arc length.
LEAD = 0.5


def _arc(refs: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(refs, axis=0), axis=1))])


def progress(states: ArrayLike, refs: ArrayLike, reach: float = REACH) -> NDArray[np.float64]:
    """σ_{j_k}, the arc length of the reference point the robot is at (steps 1-2 of the
    module docstring; :func:`stalled_mask` takes its running maximum).

    Parameters
    ----------
    states : array_like, shape (N + 1, >= 2)
        The robot's states (positions in the first two columns).
    refs : array_like, shape (N + 1, >= 2)
        The reference at the same steps.
    reach : float
        Arc length searched either side of the previous point (see the module docstring),
        >= :data:`REACH` in practice.

    Returns
    -------
    ndarray, shape (N + 1,)
    """
    p = np.asarray(states, dtype=float)[:, :2]
    r = np.asarray(refs, dtype=float)[:, :2]
    if p.shape != r.shape or len(p) == 0:
        raise ValueError(
            f"states and refs must have the same number of rows >= 1, got shapes "
            f"{np.shape(states)} and {np.shape(refs)}"
        )
    sigma = _arc(r)
    n = len(r)
    j_all = np.arange(n)
    lo_of = np.maximum(np.searchsorted(sigma, sigma - reach, "left"), j_all - MAX_INDICES)
    hi_of = np.minimum(np.searchsorted(sigma, sigma + reach, "right"), j_all + MAX_INDICES + 1)
    # the nearest reference point of the same time, r_{k-W} ... r_{k+W}, for every k
    near_j = np.empty(n, dtype=np.int64)
    near_d = np.empty(n)
    offsets = np.arange(-WINDOW, WINDOW + 1)
    for start in range(0, n, 4096):
        k = np.arange(start, min(n, start + 4096))
        cand = np.clip(k[:, None] + offsets, 0, n - 1)
        dist = np.linalg.norm(r[cand] - p[k, None], axis=-1)
        best = np.argmin(dist, axis=1)
        near_j[k] = cand[np.arange(len(k)), best]
        near_d[k] = dist[np.arange(len(k)), best]
    j = 0
    index = np.empty(n, dtype=np.int64)
    index[0] = j
    px, py = p[:, 0], p[:, 1]
    rx, ry = r[:, 0], r[:, 1]
    for k in range(1, n):
        lo, hi = lo_of[j], hi_of[j]
        d2 = (rx[lo:hi] - px[k]) ** 2 + (ry[lo:hi] - py[k]) ** 2
        best = int(d2.argmin())
        if near_d[k] < np.sqrt(d2[best]) - HYSTERESIS:
            j = int(near_j[k])
        else:
            j = int(lo) + best
        index[k] = j
    return sigma[index]


def stalled_mask(
    states: ArrayLike, refs: ArrayLike, v_max: float = 1.0, dt: float = 0.5
) -> NDArray[np.bool_]:
    """Which steps k = 0 ... N are stalled (see the module docstring for the definition).

    Parameters
    ----------
    states, refs : array_like, shape (N + 1, >= 2)
        The robot's states and the reference at the same steps.
    v_max : float
        The largest speed, m/s (the search reach is max(:data:`REACH`, 2 v_max dt)).
    dt : float
        The time step, s.

    Returns
    -------
    ndarray of bool, shape (N + 1,)
    """
    sigma = _arc(np.asarray(refs, dtype=float)[:, :2])
    reached = progress(states, refs, max(REACH, 2.0 * abs(v_max) * dt))
    pi = np.maximum.accumulate(np.minimum(reached, sigma + LEAD))
    out = np.zeros(len(pi), dtype=bool)
    if len(pi) > WINDOW:
        advance = sigma[WINDOW:] - sigma[:-WINDOW]
        moved = pi[WINDOW:] - pi[:-WINDOW]
        out[WINDOW:] = (advance >= MIN_ADVANCE) & (moved < SHARE * advance)
    return out
