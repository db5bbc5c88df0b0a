"""The OSQP fast path: one workspace per run, updated in place, warm-started.

Registered when ``osqp`` imports. Its settings are :data:`OSQP_SETTINGS`, overridable
through ``solver_options``, every key checked against :data:`OSQP_OPTIONS` first
(:func:`check_osqp_options`).
"""

from __future__ import annotations

import math
import signal
import time
from types import MappingProxyType
from typing import Any

import numpy as np

from mpc.backends.base import Backend, QPResult
from mpc.exceptions import SolverNotFound
from mpc.qp import TrackingQP
from sim.validation import within

try:  # pragma: no cover - import guard
    import osqp
except ImportError:  # pragma: no cover
    osqp = None

__all__ = ["OSQP_OPTIONS", "OSQP_SETTINGS", "OSQPBackend", "check_osqp_options", "installed"]


def installed() -> list[str]:
    """``["osqp"]`` when OSQP is installed, else ``[]``."""
    return [] if osqp is None else ["osqp"]


#: Largest integer OSQP settings take (its OSQPInt may be 32 bits).
_INT_MAX = 2**31 - 1

#: Settings of the OSQP fast path (overridable through ``solver_options``). Polishing is
#: off (an extra factorisation that rarely pays here); termination is checked every 5
#: iterations (cheap for a QP of ~50 variables, and warm starts mostly converge in 15-30);
#: adaptive rho is updated on a fixed iteration interval, so a run is reproducible (a
#: time-based interval would make iterates depend on the machine's load); max_iter bounds
#: the time of the QPs ADMM settles slowly (a plan sliding along a back-off, saturated
#: controls): one stopped there within 10 times the tolerances is "solved inaccurate",
#: which the CEC may use (``CECSettings.accept_inaccurate``); one short of that gets the
#: rest of the step's ``iteration_budget``, then the CEC's rescue solver.
OSQP_SETTINGS: MappingProxyType[str, Any] = MappingProxyType(
    {
        "verbose": False,
        "polishing": False,
        "warm_starting": True,
        "eps_abs": 1e-4,
        "eps_rel": 1e-4,
        "max_iter": 200,
        "check_termination": 5,
        "adaptive_rho": True,
        "adaptive_rho_interval": 25,
        "scaling": 10,
    }
)


#: The kinds of OSQP setting (kind, low, high, low_open, high_open) that several share.
_FLAG = ("bool", None, None, False, False)
_COUNT = ("int", 0, _INT_MAX, False, False)  # >= 0
_POSITIVE_COUNT = ("int", 1, _INT_MAX, False, False)  # >= 1
_POSITIVE = ("float", 0.0, None, True, False)  # > 0
_NONNEGATIVE = ("float", 0.0, None, False, False)  # >= 0

#: The OSQP settings ``solver_options`` may set for the ``"osqp"`` backend, each as
#: (kind, low, high, low_open, high_open): kind "bool" (True/False or 0/1), "int" or
#: "float" (finite), within the bounds (None: unbounded), as OSQP 1.x validates them on
#: set-up (where a bad value would print C-level errors and raise OSQPException).
#: ``warm_start`` and ``polish`` are OSQP's old names of ``warm_starting`` and ``polishing``.
OSQP_OPTIONS: MappingProxyType[str, tuple[str, float | None, float | None, bool, bool]] = (
    MappingProxyType(
        {
            **dict.fromkeys(
                ("verbose", "warm_starting", "warm_start", "polishing", "polish"), _FLAG
            ),
            **dict.fromkeys(("scaled_termination", "check_dualgap", "rho_is_vec"), _FLAG),
            **dict.fromkeys(("max_iter", "cg_max_iter", "cg_tol_reduction"), _POSITIVE_COUNT),
            **dict.fromkeys(
                ("scaling", "polish_refine_iter", "check_termination", "device"), _COUNT
            ),
            "adaptive_rho": ("int", 0, 3, False, False),  # 0 off, 1 iterations, 2 time, 3 KKT
            "adaptive_rho_interval": _COUNT,
            **dict.fromkeys(("rho", "sigma", "eps_prim_inf", "eps_dual_inf"), _POSITIVE),
            **dict.fromkeys(("time_limit", "delta", "adaptive_rho_fraction"), _POSITIVE),
            **dict.fromkeys(("eps_abs", "eps_rel"), _NONNEGATIVE),
            "alpha": ("float", 0.0, 2.0, True, True),
            "adaptive_rho_tolerance": ("float", 1.0, None, False, False),
            "cg_tol_fraction": ("float", 0.0, 1.0, True, True),  # OSQP refuses 1
        }
    )
)


def _osqp_value(key: str, value: Any) -> Any:
    kind, low, high, low_open, high_open = OSQP_OPTIONS[key]
    name = f"solver_options[{key!r}] for 'osqp'"
    if kind == "bool":
        if isinstance(value, (bool, np.bool_)) or (
            isinstance(value, (int, np.integer)) and value in (0, 1)
        ):
            return value
        raise TypeError(f"{name} must be True or False (or 0/1), got {value!r}")
    if key == "adaptive_rho" and isinstance(value, (bool, np.bool_)):
        return value  # True: OSQP's 1, adapted on an iteration interval
    integral = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    if kind == "int" and not integral:
        raise TypeError(f"{name} must be an int, got {value!r} ({type(value).__name__})")
    if kind == "float" and not (integral or isinstance(value, (float, np.floating))):
        raise TypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    if not within(float(value), low, high, low_open, high_open):
        text = str if kind == "int" else "{:g}".format
        lo = "" if low is None else f"{'>' if low_open else '>='} {text(low)}"
        hi = "" if high is None else f"{'<' if high_open else '<='} {text(high)}"
        bounds = " and ".join(b for b in (lo, hi) if b)
        raise ValueError(f"{name} must be a finite number {bounds}, got {value!r}")
    return value


def check_osqp_options(options: dict[str, Any]) -> dict[str, Any]:
    """``options`` for the OSQP backend, each key in :data:`OSQP_OPTIONS`; a new dict.

    Raises
    ------
    TypeError, ValueError
        Naming the key and the value (an unknown key lists the known ones).
    """
    out: dict[str, Any] = {}
    for key, value in options.items():
        if key not in OSQP_OPTIONS:
            raise ValueError(
                f"solver_options has an unknown OSQP setting {key!r} (value {value!r}); "
                f"known: {', '.join(sorted(OSQP_OPTIONS))}"
            )
        out[key] = _osqp_value(key, value)
    merged = {**OSQP_SETTINGS, **out}
    if float(merged["eps_abs"]) == 0.0 and float(merged["eps_rel"]) == 0.0:
        raise ValueError(
            "solver_options for 'osqp': eps_abs and eps_rel must not both be 0, got "
            f"eps_abs={merged['eps_abs']!r}, eps_rel={merged['eps_rel']!r}"
        )
    return out


#: What the OSQP backend calls on the compiled solver under ``osqp.OSQP`` (its
#: ``_solver``); without all of them it goes through the public wrapper.
_OSQP_DIRECT = (
    "update_data_vec",
    "update_data_mat",
    "update_settings",
    "warm_start",
    "solve",
    "info",
    "solution",
)


class OSQPBackend(Backend):
    """The fast path: one OSQP workspace, updated in place, warm-started.

    Parameters
    ----------
    qp : TrackingQP
        The QP whose sparsity pattern the workspace is set up on.
    **settings
        OSQP settings overriding :data:`OSQP_SETTINGS`.
    """

    name = "osqp"
    #: The compiled solver's methods the fast path calls (under ``osqp.OSQP``); when the
    #: installed OSQP lacks one, the public wrapper is used instead. A testing seam too:
    #: set to a name no solver has to run the wrapper path.
    DIRECT_CALLS: tuple[str, ...] = _OSQP_DIRECT

    def __init__(self, qp: TrackingQP, **settings: Any) -> None:
        if osqp is None:  # pragma: no cover
            raise SolverNotFound("osqp", [])
        self.settings = {**OSQP_SETTINGS, **settings}
        self._solved = int(osqp.SolverStatus.OSQP_SOLVED)
        self._inaccurate = int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
        # OSQP catches SIGINT (Ctrl-C) while it solves and returns this status: the
        # interrupt is then raised here, not taken for a failed QP (unless the program
        # ignores SIGINT: then it is the failed QP OSQP reports)
        self._sigint = int(getattr(osqp.SolverStatus, "OSQP_SIGINT", -1))
        # OSQP's bound for "infinite", which its Python wrapper clips l and u to
        self._infinity = float(osqp.constant("OSQP_INFTY"))
        self._setup(qp)

    def reset(self, qp: TrackingQP) -> None:
        """A fresh OSQP workspace set up on ``qp`` (its adapted rho and scaling forgotten)."""
        self._setup(qp)

    def _setup(self, qp: TrackingQP) -> None:
        self.workspace = osqp.OSQP()
        self.workspace.setup(qp.P, qp.linear_cost, qp.A, qp.lower, qp.upper, **self.settings)
        self._broken = False
        # The compiled solver under the wrapper: its update, warm start and solve take the
        # same arrays, without the wrapper's per-call bookkeeping (derivative caches, an
        # info namespace built attribute by attribute), about 0.05 ms a step here. The
        # public calls are the path when an OSQP release does not have it.
        solver = getattr(self.workspace, "_solver", None)
        self._direct = solver if all(hasattr(solver, n) for n in self.DIRECT_CALLS) else None
        self._lower = np.empty(qp.layout.n_rows)
        self._upper = np.empty(qp.layout.n_rows)
        self._max_iter = int(self.settings["max_iter"])

    @property
    def compiled(self) -> Any:
        """The compiled OSQP solver the fast path calls, or None on the wrapper's path."""
        return self._direct

    def limit_iterations(self, limit: int | None) -> None:
        """OSQP's ``max_iter`` for the following solves: ``limit``, at most the setting's."""
        own = int(self.settings["max_iter"])
        cap = own if limit is None else max(1, min(int(limit), own))
        if cap != self._max_iter:
            ws = self.workspace
            if self._direct is not None:  # what the wrapper's update_settings ends in
                ws.settings.max_iter = cap
                self._direct.update_settings(ws.settings)
            else:
                ws.update_settings(max_iter=cap)
            self._max_iter = cap

    def solve(self, qp, warm_primal=None, warm_dual=None) -> QPResult:
        """Update the linear cost, the bounds and A's values, warm-start and solve.

        Non-finite data (NaN anywhere, ±inf in the linear cost or A) is refused before it
        reaches OSQP,
        whose update would fail ("KKT matrix is not quasidefinite") and leave NaN in its
        iterates; a solve that ends with a non-finite iterate sets the workspace up
        afresh at the next call.
        """
        clock = time.perf_counter
        t0 = clock()
        # cheap sums first: a sum is finite when all terms are, and not NaN when none is
        # NaN and +inf does not meet -inf; only a failed test looks at each vector
        if not (
            math.isfinite(qp.linear_cost.sum() + qp.A.data.sum())
            and not math.isnan(qp.lower.sum())
            and not math.isnan(qp.upper.sum())
        ):
            bad = [
                name
                for name, values, inf_ok in (
                    ("linear_cost", qp.linear_cost, False),
                    ("A", qp.A.data, False),
                    ("lower", qp.lower, True),
                    ("upper", qp.upper, True),
                )
                if not bool(np.all(~np.isnan(values) if inf_ok else np.isfinite(values)))
            ]
        else:
            bad = []
        if bad:
            status = f"invalid data: non-finite values in {', '.join(bad)}"
            return QPResult(None, None, status, False, 0, clock() - t0)
        if self._broken:
            self._setup(qp)
        direct = self._direct
        if direct is not None:
            lower = np.maximum(qp.lower, -self._infinity, out=self._lower)
            upper = np.minimum(qp.upper, self._infinity, out=self._upper)
            direct.update_data_vec(q=qp.linear_cost, l=lower, u=upper)
            direct.update_data_mat(P_x=None, P_i=None, A_x=qp.A.data, A_i=None)
            if warm_primal is not None:
                direct.warm_start(warm_primal, warm_dual)
            direct.solve()
            info = direct.info
            primal = np.array(direct.solution.x)
            dual = np.array(direct.solution.y)
        else:
            ws = self.workspace
            ws.update(q=qp.linear_cost, l=qp.lower, u=qp.upper, Ax=qp.A.data)
            if warm_primal is not None:
                ws.warm_start(x=warm_primal, y=warm_dual)
            res = ws.solve(raise_error=False)
            info = res.info
            primal = np.array(res.x)
            dual = np.array(res.y)
        finite = bool(np.isfinite(primal).all()) and bool(np.isfinite(dual).all())
        self._broken = not finite
        status = int(info.status_val)
        if status == self._sigint and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
            raise KeyboardInterrupt("OSQP was interrupted (SIGINT)")
        return QPResult(
            primal=primal,
            dual=dual,
            status=str(info.status),
            success=finite and (status == self._solved or status == self._inaccurate),
            iterations=int(info.iter),
            solve_time=clock() - t0,
            primal_residual=float(info.prim_res),
            dual_residual=float(info.dual_res),
            objective=float(info.obj_val),
            accurate=status == self._solved,
        )
