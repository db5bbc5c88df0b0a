"""Baseline controllers in the ``sim`` controller protocol."""

from __future__ import annotations

import numpy as np

from sim.model import wrap_angle
from sim.scenario import Scenario, course
from sim.simulate import check_state, check_step
from sim.validation import check_number

__all__ = ["PController"]


class PController:
    """The course starter code's proportional controller, the baseline.

    ``v = k_v ‖p − r_k‖`` and ``omega = k_w wrap(alpha_k − theta)``, each clipped to the
    scenario's limits.

    Parameters
    ----------
    scenario : Scenario, optional
        Supplies the reference and the limits; :func:`sim.course` by default.
    k_v, k_w : float
        Gains, >= 0 (the starter's 0.55 and 1.0 by default).

    Raises
    ------
    TypeError
        If ``scenario`` is not a :class:`sim.Scenario`.
    ValueError
        If a gain is not a finite number >= 0.

    Notes
    -----
    Calling ``controller(k, x)`` raises ``TypeError`` if ``k`` is not an int (Python or
    numpy; bools, floats and strings are refused, :func:`sim.simulate.check_step`),
    ``ValueError`` if ``k`` < 0, if ``x`` is not 3 finite numbers, or if the reference is
    not finite at step ``k``.
    """

    def __init__(self, scenario: Scenario | None = None, k_v: float = 0.55, k_w: float = 1.0):
        if scenario is not None and not isinstance(scenario, Scenario):
            raise TypeError(f"scenario must be a sim.Scenario or None, got {scenario!r}")
        self.k_v = check_number("k_v", k_v, 0.0)
        self.k_w = check_number("k_w", k_w, 0.0)
        self.scenario = course() if scenario is None else scenario

    def __call__(self, k: int, x: np.ndarray) -> np.ndarray:
        k = check_step(k)
        x = check_state(x)
        ref = self.scenario.references(k)
        if not np.all(np.isfinite(ref)):
            raise ValueError(
                f"reference(k) must be finite, got {ref.tolist()} at step k={k} of scenario "
                f"{self.scenario.name!r}"
            )
        v = self.k_v * np.hypot(x[0] - ref[0], x[1] - ref[1])
        w = self.k_w * wrap_angle(ref[2] - x[2])
        return self.scenario.clip_control(np.array([v, w]))
