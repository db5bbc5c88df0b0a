"""Receding-horizon certainty-equivalent control of the unicycle as sequential QPs.

``mpc.CEC(scenario)`` is a controller in the ``sim`` protocol; its QP is assembled in
:mod:`mpc.qp` on a fixed sparsity pattern and solved by the OSQP fast path or any
backend of :func:`available_solvers`. ``mpc.NLP(scenario)`` is the seed's full nonlinear
CEC on CasADi + IPOPT (extra ``nlp``), the reference baseline, configured by
``mpc.NLPSettings`` (or by a ``CECSettings``, to pose the CEC's problem).
"""

from mpc.backends import OSQP_SETTINGS, QPResult, available_solvers, make_backend
from mpc.backoff import noise_margins, position_std
from mpc.cec import CEC
from mpc.exceptions import SolverNotFound
from mpc.layout import QPLayout
from mpc.linearize import halfspaces, linearize, unwrap_headings
from mpc.nlp import NLP, NLPPlan, NLPSettings
from mpc.plan import Event, Fallback, Plan, Status, StepInfo
from mpc.qp import TrackingQP
from mpc.settings import (
    CECSettings,
    CostSettings,
    EscapeSettings,
    SafetySettings,
    SlackSettings,
    SQPSettings,
)

__all__ = [
    "CEC",
    "NLP",
    "OSQP_SETTINGS",
    "CECSettings",
    "CostSettings",
    "EscapeSettings",
    "Event",
    "Fallback",
    "NLPPlan",
    "NLPSettings",
    "Plan",
    "QPLayout",
    "QPResult",
    "SQPSettings",
    "SafetySettings",
    "SlackSettings",
    "SolverNotFound",
    "Status",
    "StepInfo",
    "TrackingQP",
    "available_solvers",
    "halfspaces",
    "linearize",
    "make_backend",
    "noise_margins",
    "position_std",
    "unwrap_headings",
]
