"""Safety logic shared by every controller: back-off, escape check, fallback vocabulary.

:mod:`sim.safety.backoff` is the noise back-off (σ_t of the predicted positions, κ₁ from
the risk budget, the margins m_t); :mod:`sim.safety.escape` is the escape check (turn away,
then drive off, scored by the exact rollout against a noise allowance) that ``mpc.CEC`` and
``gpi.Policy`` both use;
:mod:`sim.safety.fallback` names how a step's control was obtained (:class:`Fallback`), the
value of every controller's ``step_info()["fallback"]``.
"""

from sim.safety import backoff, escape
from sim.safety.fallback import Fallback

__all__ = ["Fallback", "backoff", "escape"]
