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
GPI policy when no candidate keeps its margin).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.geometry import clearance as geometry_clearance
from sim.model import rollout
from sim.scenario import Scenario

__all__ = ["DEFAULT_BACKOFF", "DEFAULT_STEPS", "LATTICE", "escape_margins", "escape_sequences"]

#: Speeds and turn rates of the constant-control escape sequences (spread over the limits).
LATTICE = (5, 5)
#: Steps of the rollout and its back-off κ (noise deviations per √step) that both
#: controllers use by default (``mpc.CECSettings.escape_steps`` / ``escape_backoff``, the
#: GPI policy's escape).
DEFAULT_STEPS = 4
DEFAULT_BACKOFF = 3.0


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
    sigma = max(float(scenario.noise_std[0]), float(scenario.noise_std[1]))
    spread = float(backoff) * sigma * np.sqrt(np.arange(1, steps + 1))
    margin = np.min(clearance - spread, axis=1)
    return float(margin[0]) if single else margin
