"""The reference window a receding-horizon controller reads: validated once, by step.

A controller at step k reads the reference at k + 1 ... k + N. :class:`sim.Scenario`
validates a non-periodic reference over its ``steps`` plus
:data:`sim.scenario.REFERENCE_HORIZON_ALLOWANCE` steps; a longer horizon reads further,
and :class:`ReferenceWindow` validates those steps too when the controller is built. A
periodic reference is validated over one period, which covers every step.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sim.scenario import REFERENCE_HORIZON_ALLOWANCE, Scenario, check_reference_values

__all__ = ["ReferenceWindow"]


class ReferenceWindow:
    """Which steps ``k`` a controller of ``horizon`` steps may be called at on ``scenario``.

    Parameters
    ----------
    scenario : Scenario
        The scenario (its reference was validated when it was built).
    horizon : int
        N, the steps read past k.

    Attributes
    ----------
    last_step : int or None
        The largest k whose window k + 1 ... k + N has been validated (at least
        ``scenario.steps - 1``); None for a periodic reference (every k).

    Raises
    ------
    ValueError
        If the reference fails, has the wrong shape or is not finite at a step
        ``scenario.steps - 1 + horizon`` or earlier (naming the horizon and the step).
    """

    def __init__(self, scenario: Scenario, horizon: int) -> None:
        self.horizon = int(horizon)
        if scenario.period is not None:
            self.last_step: int | None = None
            return
        checked = scenario.steps + REFERENCE_HORIZON_ALLOWANCE  # validated by the scenario
        needed = scenario.steps - 1 + self.horizon
        if needed > checked:
            k = np.arange(needed + 1)
            try:
                values = scenario.references(k)
                check_reference_values(values, k)
            except Exception as exc:
                raise ValueError(
                    f"horizon={self.horizon} reads the reference up to step {needed} "
                    f"(steps - 1 + horizon), past the {checked} the scenario validated, "
                    f"and there: {type(exc).__name__}: {exc}"
                ) from None
            checked = needed
        self.last_step = checked - self.horizon

    def check_step(self, k: Any) -> int:
        """``k`` as an int: an int or numpy integer >= 0 (and <= :attr:`last_step`).

        Raises
        ------
        TypeError
            For a bool, a float, a string or anything else that is not an integer.
        ValueError
            For k < 0 or a k whose window was not validated.
        """
        if type(k) is not int:
            if isinstance(k, (bool, np.bool_)) or not isinstance(k, (int, np.integer)):
                raise TypeError(f"k must be an int (the step), got {k!r} ({type(k).__name__})")
            k = int(k)
        if k < 0 or (self.last_step is not None and k > self.last_step):
            last = "" if self.last_step is None else f" and <= {self.last_step}"
            raise ValueError(
                f"k must be >= 0{last} (the steps whose reference window k+1..k+"
                f"{self.horizon} was validated), got {k}"
            )
        return k
