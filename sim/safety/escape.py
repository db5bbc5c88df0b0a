"""The escape check shared by the controllers: how far a control sequence keeps off danger.

A robot that has stopped beside an obstacle and turns in place is not moved by its
control, but the motion noise random-walks it, uncorrected, for as long as it lingers: a
test of the next position alone (standing still never comes closer) does not see it. The
escape margin of a control sequence counts that noise: the sequence is rolled out exactly
(noise-free Euler unicycle) and

    margin = min_t [clearance(p_t) − κ σ_p √t],   t = 1 ... H,

with σ_p one step's position noise (the larger of σ_x, σ_y) and κ the back-off in standard
deviations. A controller whose own next steps have a negative margin takes the best of
:func:`escape_sequences` instead, when it does better (``mpc.CEC``'s ``escape_steps``, the
GPI policy when no candidate keeps its margin). Standing still has the same margin
whichever way the robot turns, so :func:`best_escape` breaks such ties towards
:func:`away_heading`: a robot that must wait turns to face the open side, and can drive
off when it can (the first-listed turn made it turn back and forth, facing the wall).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.geometry import clearance as geometry_clearance
from sim.geometry import point_distances
from sim.model import rollout, wrap_angle
from sim.scenario import Scenario

__all__ = [
    "DEFAULT_BACKOFF",
    "DEFAULT_STEPS",
    "LATTICE",
    "MIN_AWAY_SCALE",
    "TIE",
    "away_heading",
    "best_escape",
    "escape_margins",
    "escape_sequences",
    "position_noise",
]

#: Speeds and turn rates of the constant-control escape sequences (spread over the limits).
LATTICE = (5, 5)
#: Steps of the rollout and its back-off κ (noise deviations per √step) that both
#: controllers use by default (``mpc.CECSettings.escape_steps`` / ``escape_backoff``, the
#: GPI policy's escape).
DEFAULT_STEPS = 4
DEFAULT_BACKOFF = 3.0
#: Margins within this many metres of the best are a tie (:func:`best_escape`): the
#: sequences that stand still and only turn have equal margins up to rounding.
TIE = 1e-9
#: The least distance scale (m) the controllers pass to :func:`away_heading` (one step's
#: position noise otherwise): a noise-free scenario still weighs its walls and discs.
MIN_AWAY_SCALE = 1e-3


def position_noise(scenario: Scenario) -> float:
    """σ_p, one step's position noise (m): the larger of the scenario's σ_x and σ_y."""
    return max(float(scenario.noise_std[0]), float(scenario.noise_std[1]))


def escape_sequences(scenario: Scenario, steps: int) -> NDArray[np.float64]:
    """The candidate escape sequences, shape (C, steps, 2), within the scenario's limits.

    Constant controls on a 5 × 5 lattice of the limits, and "turn in place at the largest
    turn rate either way for j steps, then drive straight at full speed", j = 1 ... steps − 1
    (turn away first, then leave: a robot facing an obstacle cannot back away).
    """
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be an int >= 1, got {steps!r}")
    steps = int(steps)
    v_lo, v_hi = scenario.v_range
    w_lo, w_hi = scenario.w_range
    v_stop = float(np.clip(0.0, v_lo, v_hi))
    speeds = np.linspace(v_lo, v_hi, LATTICE[0])
    turns = np.linspace(w_lo, w_hi, LATTICE[1])
    const = np.stack(np.meshgrid(speeds, turns, indexing="ij"), axis=-1).reshape(-1, 1, 2)
    sequences = [np.repeat(const, steps, axis=1)]
    for w in (w_lo, w_hi):
        for j in range(1, steps):
            seq = np.empty((1, steps, 2))
            seq[0, :j] = v_stop, w
            seq[0, j:] = v_hi, 0.0
            sequences.append(seq)
    return np.concatenate(sequences)


def escape_margins(
    scenario: Scenario,
    x: ArrayLike,
    controls: ArrayLike,
    backoff: float,
    k: int | None = None,
    discs: NDArray[np.float64] | None = None,
) -> NDArray[np.float64] | float:
    """min_t [clearance(p_t) − κ σ_p √t] of the exact rollouts of control sequences from x.

    Parameters
    ----------
    scenario : Scenario
        Obstacles, box, time step and noise.
    x : array_like, shape (3,)
        The state the sequences start from.
    controls : array_like, shape (H, 2) or (C, H, 2)
        One sequence, or C of them.
    backoff : float
        κ >= 0, standard deviations of one step's position noise per √step.
    k : int, optional
        The step ``x`` is measured at: rollout position t is checked against the moving
        obstacles where they are at step k + t. Required when the scenario has moving
        obstacles; ignored without them.
    discs : ndarray, shape (H, n, 3), optional
        Every disc at steps k + 1 ... k + H (``scenario.obstacles_at(k + 1 + arange(H))``),
        when the caller has them tabulated: the same margins, without recomputing them.

    Returns
    -------
    float or ndarray, shape (C,)
        The margin in metres of each sequence (a float for one sequence).
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(controls, dtype=float)
    single = u.ndim == 2
    if single:
        u = u[None]
    if x.shape != (3,) or u.ndim != 3 or u.shape[-1] != 2 or u.shape[1] < 1:
        raise ValueError(
            f"need x of shape (3,) and controls of shape (H, 2) or (C, H, 2), got "
            f"{x.shape} and {np.shape(controls)}"
        )
    steps = u.shape[1]
    positions = rollout(x, u, scenario.dt)[..., :2]
    if discs is not None and scenario.moving_obstacles:
        clearance = geometry_clearance(positions, scenario.bounds, discs[:steps])
    elif scenario.moving_obstacles:
        if k is None:
            raise ValueError(
                f"k (the step x is at) must be given for scenario {scenario.name!r}, which "
                "has moving obstacles; got k=None"
            )
        clearance = scenario.clearance(positions, k=int(k) + np.arange(1, steps + 1))
    else:
        clearance = scenario.clearance(positions)
    spread = float(backoff) * position_noise(scenario) * np.sqrt(np.arange(1, steps + 1))
    margin = np.min(clearance - spread, axis=1)
    return float(margin[0]) if single else margin


def away_heading(
    position: ArrayLike, bounds: tuple[float, float, float, float], discs: ArrayLike, scale: float
) -> float | None:
    """The heading (rad) that points away from the walls and discs nearest ``position``.

    Each wall and disc pushes along its outward normal with weight exp(−(d − d_min) /
    ``scale``), d its signed distance: the nearest dominates, and in a corner, or between
    a disc and a wall, the push points out of it. None where the pushes cancel.

    Parameters
    ----------
    position : array_like, shape (2,)
        The point, m.
    bounds : (xmin, xmax, ymin, ymax)
        The box's walls, m.
    discs : array_like, shape (n, 3)
        Centre x, centre y and radius of each disc, m (n may be 0).
    scale : float
        > 0, m: distances further than the nearest by a few ``scale`` hardly push (the
        controllers pass one step's position noise, floored at :data:`MIN_AWAY_SCALE`).

    Raises
    ------
    ValueError
        If ``scale`` is not a finite number > 0.
    """
    if not (math.isfinite(float(scale)) and float(scale) > 0.0):
        raise ValueError(f"scale must be a finite number > 0 (m), got {scale!r}")
    px, py = (float(v) for v in np.asarray(position, dtype=float)[:2])
    obstacles = np.asarray(discs, dtype=float).reshape(-1, 3)
    d = point_distances(px, py, bounds, np.ascontiguousarray(obstacles.T))
    w = np.exp(-(d - d.min()) / float(scale))
    gx, gy = w[0] - w[1], w[2] - w[3]  # the walls: xmin, xmax, ymin, ymax
    if len(obstacles):
        dx, dy = px - obstacles[:, 0], py - obstacles[:, 1]
        norm = np.hypot(dx, dy)
        norm[norm == 0.0] = 1.0
        gx += float(np.sum(w[4:] * dx / norm))
        gy += float(np.sum(w[4:] * dy / norm))
    if math.hypot(gx, gy) < 1e-12:
        return None
    return math.atan2(gy, gx)


def best_escape(
    margins: NDArray[np.float64],
    candidates: NDArray[np.float64],
    heading: float,
    dt: float,
    away: float | None,
) -> int:
    """The index of the escape to take: the largest of ``margins``; among those within
    :data:`TIE` of it, the one whose first control turns ``heading`` nearest to ``away``
    (:func:`away_heading`; no tie-break when None).

    ``candidates`` (C, H, 2) are the sequences whose ``margins`` (C,) were computed (−inf
    for those not allowed); ``heading`` the robot's, rad; ``dt`` the step, s.
    """
    best = int(np.argmax(margins))
    ties = margins >= margins[best] - TIE
    if away is None or np.count_nonzero(ties) < 2:
        return best
    off = np.abs(wrap_angle(away - (heading + dt * candidates[:, 0, 1])))
    return int(np.argmin(np.where(ties, off, np.inf)))
