"""The shared vocabulary of how a controller's step obtained its control.

Every controller of the toolkit reports, in its ``step_info()["fallback"]``, either ``""``
(its own solution was used as it was) or a :class:`Fallback` value: ``mpc.CEC`` through its
guard's ordered chain (:mod:`mpc.guard`), ``gpi.Policy`` when no candidate control keeps the
safety margin and the escape sequence is taken. :func:`sim.simulate` collects the values per
step and :class:`sim.Evaluation` pools their shares, so one name means one thing everywhere.
"""

from __future__ import annotations

from enum import Enum

__all__ = ["Fallback"]


class Fallback(str, Enum):
    """How a step's control was obtained when the controller's own solution was not used.

    A ``str`` enum: ``Fallback.STOP == "stop"``; ``step_info()["fallback"]`` holds its
    ``value`` (a plain ``str``), or ``""`` when no fallback was taken.
    """

    RESCUE = "rescue"  #: the rescue solver solved the QP the main one failed on
    SHIFTED = "shifted"  #: the previous plan, shifted by one step
    STOP = "stop"  #: stop (or drive away when that gains clearance) and turn
    ESCAPE = "escape"  #: the control lingered near an obstacle; an escape sequence instead
    SLOWED = "slowed"  #: the plan's first step entered the first back-off; its speed cut

    def __str__(self) -> str:
        return self.value
