"""The fingerprint of what a scenario's error MDP depends on.

A GPI policy is valid for every scenario that poses the same MDP: the same reference over
one period, obstacles, box, time step, noise and control limits. The start state, the run
length ``steps`` and the name do not enter a periodic MDP, so they do not enter the
fingerprint either (a policy solved for the 240-step course also drives
``course().replace(steps=100)``). A reference that is not periodic is solved over the run
itself (:mod:`gpi.backward`), so there ``steps`` and the reference over ``steps + 1``
steps are covered.
"""

from __future__ import annotations

import hashlib

import numpy as np

from sim.scenario import Scenario
from sim.validation import check_instance

__all__ = ["REFERENCE_DECIMALS", "mdp_fingerprint"]

#: Reference values are rounded to this many decimals before hashing, so that the last
#: bits of a trigonometric evaluation on another platform do not change the fingerprint.
REFERENCE_DECIMALS = 12


def mdp_fingerprint(scenario: Scenario) -> str:
    """A hex digest (16 characters) of every number the scenario's error MDP depends on.

    Covered: the reference's period and its values over one period (not periodic: the
    run length ``steps`` and the reference over ``steps + 1`` steps), the obstacles, the
    bounds, ``dt``, ``noise_std``, ``v_range`` and ``w_range``; with moving obstacles
    (always solved over the run's steps) also ``steps`` and every moving disc at
    k = 0 ... ``steps`` (a static scenario's digest is unchanged). Not covered: ``x0``,
    ``name``, and ``steps`` of a periodic reference without moving obstacles.

    Raises
    ------
    TypeError
        If ``scenario`` is not a :class:`sim.Scenario`.
    """
    check_instance("scenario", scenario, Scenario, "a sim.Scenario")
    if scenario.moving_obstacles:
        digest = hashlib.sha256(b"gpi.mdp.moving/1")
        time_part = {
            "steps": np.array([scenario.steps], dtype=np.float64),
            "period": np.array([-1.0 if scenario.period is None else scenario.period]),
            "moving": np.round(
                scenario.obstacles_at(np.arange(scenario.steps + 1))[:, len(scenario.obstacles) :],
                REFERENCE_DECIMALS,
            ),
        }
        n_refs = scenario.steps + 1
    elif scenario.period is None:
        digest = hashlib.sha256(b"gpi.mdp.finite/1")
        time_part = {"steps": np.array([scenario.steps], dtype=np.float64)}
        n_refs = scenario.steps + 1
    else:
        digest = hashlib.sha256(b"gpi.mdp/1")
        time_part = {"period": np.array([scenario.period], dtype=np.float64)}
        n_refs = scenario.period
    parts = {
        **time_part,
        "reference": np.round(scenario.references(np.arange(n_refs)), REFERENCE_DECIMALS),
        "obstacles": scenario.obstacles,
        "bounds": np.array(scenario.bounds),
        "dt": np.array([scenario.dt]),
        "noise_std": np.array(scenario.noise_std),
        "limits": np.array([*scenario.v_range, *scenario.w_range]),
    }
    for name, part in parts.items():
        arr = np.ascontiguousarray(part, dtype=np.float64) + 0.0  # -0.0 hashes as 0.0
        digest.update(f"{name}{arr.shape}".encode())
        digest.update(arr.tobytes())
    return digest.hexdigest()[:16]
