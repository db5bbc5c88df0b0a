"""Safety logic shared by every controller: the noise back-off and the escape check.

:mod:`sim.safety.escape` is the escape check (turn away, then drive off, scored by the exact
rollout against a noise allowance) that ``mpc.CEC`` and ``gpi.Policy`` both use.
"""

from sim.safety import escape

__all__ = ["escape"]
