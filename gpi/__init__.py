"""Generalized policy iteration on the discretised error-state MDP of a tracking scenario.

``gpi.solve(scenario)`` builds the MDP with separable transitions (:func:`build`,
:class:`MDP`) on a :class:`Grid`, solves it by GPI with backward Gauss-Seidel sweeps over
the cyclic time slices (in this process, or over Ray actors with ``backend="ray"``), and
returns a :class:`Policy`, a controller in the ``sim`` protocol that can be saved and
loaded. States are ``(t, theta, x, y)`` in this order everywhere.
"""

from gpi.cache import cache_dir, cache_key, cache_path, solve_cached
from gpi.exceptions import PolicyFileError, ScenarioMismatchError
from gpi.fingerprint import mdp_fingerprint
from gpi.grid import Grid, axis_nodes, periodic_axis_nodes
from gpi.mdp import MDP, Parameters, build
from gpi.policy import Policy, interpolate
from gpi.result import SolveResult
from gpi.solver import solve, solve_mdp
from gpi.spreading import hat_weights, periodic_hat_weights

__all__ = [
    "MDP",
    "Grid",
    "Parameters",
    "Policy",
    "PolicyFileError",
    "ScenarioMismatchError",
    "SolveResult",
    "axis_nodes",
    "build",
    "cache_dir",
    "cache_key",
    "cache_path",
    "hat_weights",
    "interpolate",
    "mdp_fingerprint",
    "periodic_axis_nodes",
    "periodic_hat_weights",
    "solve",
    "solve_cached",
    "solve_mdp",
]
