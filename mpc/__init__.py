"""Receding-horizon certainty-equivalent control of the unicycle as sequential QPs.

``mpc.CEC(scenario)`` is a controller in the ``sim`` protocol; ``mpc.NLP(scenario)`` is the
seed's full nonlinear CEC on CasADi + IPOPT (extra ``nlp``), the reference baseline.

Modules, one concept each:

* :mod:`mpc.settings`: the settings by concern (cost, safety, SQP and solver, slacks,
  escape), shared by CEC and NLP;
* :mod:`sim.safety.backoff` (in sim, shared): σ_t of the predicted positions, κ₁ from the
  risk budget, m_t;
* :mod:`mpc.linearize`: the unicycle's linearisation, the obstacles' half-spaces, headings;
* :mod:`mpc.layout`: where the variables and rows sit in the QP;
* :mod:`mpc.qp`: :class:`TrackingQP`, assembled once, updated in place each step;
* :mod:`mpc.backends`: the QP solvers, one module each (OSQP fast path, qpsolvers, cvxpy);
* :mod:`mpc.sqp`: one step's budgeted SQP iterations;
* :mod:`mpc.guard`: the ordered fallback chain of a step, in one place;
* :mod:`mpc.window`: the reference steps a horizon reads, validated;
* :mod:`mpc.horizon`: the horizon and the gap cap chosen per scenario (noise-free runs);
* :mod:`mpc.field`: the shortest-path field that pulls the plan round obstacles;
* :mod:`mpc.plan`: :class:`Plan`, its :class:`Status`, :class:`Fallback` and the
  :class:`StepInfo` schema;
* :mod:`mpc.cec`, :mod:`mpc.nlp`: the controllers; :mod:`mpc.problem` re-exports the
  names it had before the split.
"""

from mpc.backends import OSQP_SETTINGS, QPResult, available_solvers, make_backend
from mpc.cec import CEC
from mpc.exceptions import SolverNotFound
from mpc.layout import QPLayout
from mpc.linearize import halfspaces, linearize, unwrap_headings
from mpc.nlp import NLP, NLPPlan, NLPSettings
from mpc.plan import Event, Plan, Status, StepInfo
from mpc.qp import TrackingQP
from mpc.settings import (
    CECSettings,
    CostSettings,
    EscapeSettings,
    SafetySettings,
    SlackSettings,
    SQPSettings,
)
from sim.safety.backoff import noise_margins, position_std
from sim.safety.fallback import Fallback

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
