"""The reference window a receding-horizon controller reads: validated once, by step.

A controller at step k reads the reference at k + 1 ... k + N. :class:`sim.Scenario`
validates a non-periodic reference over its ``steps`` plus
:data:`sim.scenario.REFERENCE_HORIZON_ALLOWANCE` steps; a longer horizon reads further,
and :class:`ReferenceWindow` validates those steps too when the controller is built. A
periodic reference is validated over one period, which covers every step.
"""

from __future__ import annotations

from typing import Any

from sim.scenario import REFERENCE_HORIZON_ALLOWANCE, Scenario
from sim.simulate import check_reference_horizon, check_step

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
            check_reference_horizon(scenario, self.horizon)  # raises naming the step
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
        k = check_step(k)
        if k < 0 or (self.last_step is not None and k > self.last_step):
            last = "" if self.last_step is None else f" and <= {self.last_step}"
            raise ValueError(
                f"k must be >= 0{last} (the steps whose reference window k+1..k+"
                f"{self.horizon} was validated), got {k}"
            )
        return k
