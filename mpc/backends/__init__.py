"""QP backends: the hand-built OSQP fast path, any qpsolvers solver, and a cvxpy reference.

Every backend solves the same :class:`mpc.qp.TrackingQP` and returns a
:class:`QPResult` whose ``primal`` is in the QP's variable layout (``qp.layout.variables``)
and whose ``dual``, when given, in its row layout (``qp.layout.rows``):

* ``"osqp"`` keeps one OSQP workspace for the whole run, set up once on the QP's fixed
  sparsity pattern; each solve only updates the linear cost, the bounds and A's values
  (OSQP's q, l, u and Ax; this refactors the
  KKT matrix numerically, not symbolically) and warm-starts from the shifted previous
  primal and dual solution;
* any name in ``qpsolvers.available_solvers`` (``"clarabel"``, ``"daqp"``, ``"proxqp"``,
  ``"piqp"``, ``"highs"``, ``"scs"``, ...) converts the QP to qpsolvers' form
  (``G z <= h``, ``A z = b``, ``lb <= z <= ub``) and calls ``qpsolvers.solve_problem``;
* ``"cvxpy"`` writes the same QP readably in cvxpy (parameters for what changes, so it is
  compiled once) — the reference the others are tested against.

Backends are registered by try-import, one module each (:mod:`mpc.backends.osqp`,
:mod:`mpc.backends.qpsolvers`, :mod:`mpc.backends.cvxpy`; the interface in
:mod:`mpc.backends.base`): :func:`available_solvers` lists what is installed.
"""

from __future__ import annotations

import importlib
import math
from typing import Any

import numpy as np

from mpc.backends import cvxpy as _cvxpy
from mpc.backends import osqp as _osqp
from mpc.backends import qpsolvers as _qpsolvers
from mpc.backends.base import Backend, QPResult
from mpc.backends.cvxpy import CvxpyBackend
from mpc.backends.osqp import OSQP_OPTIONS, OSQP_SETTINGS, OSQPBackend, check_osqp_options
from mpc.backends.qpsolvers import QpsolversBackend
from mpc.exceptions import SolverNotFound
from mpc.qp import TrackingQP

__all__ = [
    "OSQP_OPTIONS",
    "OSQP_SETTINGS",
    "Backend",
    "CvxpyBackend",
    "OSQPBackend",
    "QPResult",
    "QpsolversBackend",
    "available_solvers",
    "check_solver_options",
    "make_backend",
]

#: Keywords the CEC passes to a qpsolvers or cvxpy solve itself.
_RESERVED = {"initvals", "problem"}


def _option_value(solver: str, key: str, value: Any) -> Any:
    """A generic option value: a bool, a str, None or a finite real number."""
    if value is None or isinstance(value, (bool, np.bool_, str)):
        return value
    if isinstance(value, (int, np.integer, float, np.floating)):
        if not math.isfinite(float(value)):
            raise ValueError(
                f"solver_options[{key!r}] for {solver!r} must be finite, got {value!r}"
            )
        return value
    raise TypeError(
        f"solver_options[{key!r}] for {solver!r} must be a bool, a str, None or a real "
        f"number, got {value!r} ({type(value).__name__})"
    )


def check_solver_options(solver: str, options: Any) -> dict[str, Any] | None:
    """``options`` for the backend ``solver``, validated; a new dict (or None).

    For ``"osqp"`` every key must be one of :data:`OSQP_OPTIONS`, of its kind and within
    its range (``eps_abs`` and ``eps_rel`` not both 0); for the other backends (whose
    keywords are solver-specific and forwarded as they are) the keys must be str and the
    values bools, strs, None or finite real numbers, and cvxpy's ``solver`` an installed
    cvxpy solver.

    Raises
    ------
    TypeError
        If ``options`` is not a dict or None, or a value has the wrong type (naming the
        key and the value).
    ValueError
        For an unknown key (listing the known ones) or a value out of range.
    """
    if options is None:
        return None
    if not isinstance(options, dict):
        raise TypeError(f"solver_options must be a dict or None, got {options!r}")
    for key in options:
        if not isinstance(key, str):
            raise TypeError(f"solver_options keys must be str, got {key!r}")
    if solver == "osqp":
        return check_osqp_options(options)
    out: dict[str, Any] = {}
    for key, value in options.items():
        if key in _RESERVED:
            raise ValueError(f"solver_options[{key!r}] is set by the CEC itself, got {value!r}")
        out[key] = _option_value(solver, key, value)
    if solver == "cvxpy" and "solver" in out:
        name = out["solver"]
        installed = importlib.import_module("cvxpy").installed_solvers()
        if not isinstance(name, str) or name.upper() not in installed:
            raise ValueError(
                f"solver_options['solver'] for 'cvxpy' must be an installed cvxpy solver "
                f"({', '.join(installed)}), got {name!r}"
            )
    return out


def available_solvers() -> list[str]:
    """Names accepted by ``CEC(solver=...)`` on this machine, sorted.

    ``"osqp"`` (the fast path), ``"cvxpy"`` when cvxpy is installed, and every solver
    qpsolvers finds installed.
    """
    return sorted({*_osqp.installed(), *_cvxpy.installed(), *_qpsolvers.installed()})


def make_backend(name: str, qp: TrackingQP, options: dict[str, Any] | None = None) -> Backend:
    """The backend called ``name`` for ``qp``.

    Raises
    ------
    SolverNotFound
        If ``name`` is not one of :func:`available_solvers`.
    """
    options = dict(options or {})
    if not isinstance(name, str) or name not in available_solvers():
        raise SolverNotFound(name, available_solvers())
    if name == "osqp":
        return OSQPBackend(qp, **options)
    if name == "cvxpy":
        return CvxpyBackend(qp, **options)
    return QpsolversBackend(qp, name, **options)
