"""Baseline controllers in the ``sim`` controller protocol."""

from __future__ import annotations

import numpy as np

from sim.model import wrap_angle
from sim.scenario import Scenario, course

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
    """

    def __init__(self, scenario: Scenario | None = None, k_v: float = 0.55, k_w: float = 1.0):
        for name, gain in (("k_v", k_v), ("k_w", k_w)):
            if not (np.isfinite(gain) and gain >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {gain!r}")
        self.scenario = course() if scenario is None else scenario
        self.k_v = float(k_v)
        self.k_w = float(k_w)

    def __call__(self, k: int, x: np.ndarray) -> np.ndarray:
        ref = self.scenario.references(k)
        v = self.k_v * np.hypot(x[0] - ref[0], x[1] - ref[1])
        w = self.k_w * wrap_angle(ref[2] - x[2])
        return self.scenario.clip_control(np.array([v, w]))
