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

Backends are registered by try-import: :func:`available_solvers` lists what is installed.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import time
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mpc.exceptions import SolverNotFound
from mpc.qp import TrackingQP

try:  # pragma: no cover - import guards
    import osqp
except ImportError:  # pragma: no cover
    osqp = None
try:  # pragma: no cover
    import qpsolvers
except ImportError:  # pragma: no cover
    qpsolvers = None
# cvxpy is heavy (seconds to import) and optional: found here, imported on first use.
_HAVE_CVXPY = importlib.util.find_spec("cvxpy") is not None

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


#: The OSQP settings ``solver_options`` may set for the ``"osqp"`` backend, each as
#: (kind, low, high, low_open, high_open): kind "bool" (True/False or 0/1), "int" or
#: "float" (finite), within the bounds (None: unbounded), as OSQP 1.x validates them on
#: set-up (where a bad value would print C-level errors and raise OSQPException).
OSQP_OPTIONS: MappingProxyType[str, tuple[str, float | None, float | None, bool, bool]] = (
    MappingProxyType(
        {
            "verbose": ("bool", None, None, False, False),
            "warm_starting": ("bool", None, None, False, False),
            "warm_start": ("bool", None, None, False, False),  # OSQP's old name
            "polishing": ("bool", None, None, False, False),
            "polish": ("bool", None, None, False, False),  # OSQP's old name
            "scaled_termination": ("bool", None, None, False, False),
            "check_dualgap": ("bool", None, None, False, False),
            "rho_is_vec": ("bool", None, None, False, False),
            "max_iter": ("int", 1, _INT_MAX, False, False),
            "scaling": ("int", 0, _INT_MAX, False, False),
            "polish_refine_iter": ("int", 0, _INT_MAX, False, False),
            "check_termination": ("int", 0, _INT_MAX, False, False),
            "adaptive_rho": ("int", 0, 3, False, False),  # 0 off, 1 iterations, 2 time, 3 KKT
            "adaptive_rho_interval": ("int", 0, _INT_MAX, False, False),
            "cg_max_iter": ("int", 1, _INT_MAX, False, False),
            "cg_tol_reduction": ("int", 1, _INT_MAX, False, False),
            "device": ("int", 0, _INT_MAX, False, False),
            "rho": ("float", 0.0, None, True, False),
            "sigma": ("float", 0.0, None, True, False),
            "alpha": ("float", 0.0, 2.0, True, True),
            "eps_abs": ("float", 0.0, None, False, False),
            "eps_rel": ("float", 0.0, None, False, False),
            "eps_prim_inf": ("float", 0.0, None, True, False),
            "eps_dual_inf": ("float", 0.0, None, True, False),
            "time_limit": ("float", 0.0, None, True, False),
            "delta": ("float", 0.0, None, True, False),
            "adaptive_rho_tolerance": ("float", 1.0, None, False, False),
            "adaptive_rho_fraction": ("float", 0.0, None, True, False),
            "cg_tol_fraction": ("float", 0.0, 1.0, True, False),
        }
    )
)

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
    number = float(value)
    ok = math.isfinite(number)
    if ok and low is not None:
        ok = number > low if low_open else number >= low
    if ok and high is not None:
        ok = number < high if high_open else number <= high
    if not ok:
        text = str if kind == "int" else "{:g}".format
        lo = "" if low is None else f"{'>' if low_open else '>='} {text(low)}"
        hi = "" if high is None else f"{'<' if high_open else '<='} {text(high)}"
        bounds = " and ".join(b for b in (lo, hi) if b)
        raise ValueError(f"{name} must be a finite number {bounds}, got {value!r}")
    return value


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
    out: dict[str, Any] = {}
    for key, value in options.items():
        if not isinstance(key, str):
            raise TypeError(f"solver_options keys must be str, got {key!r}")
        if solver == "osqp":
            if key not in OSQP_OPTIONS:
                raise ValueError(
                    f"solver_options has an unknown OSQP setting {key!r} (value {value!r}); "
                    f"known: {', '.join(sorted(OSQP_OPTIONS))}"
                )
            out[key] = _osqp_value(key, value)
            continue
        if key in _RESERVED:
            raise ValueError(f"solver_options[{key!r}] is set by the CEC itself, got {value!r}")
        out[key] = _option_value(solver, key, value)
    if solver == "osqp":
        merged = {**OSQP_SETTINGS, **out}
        if float(merged["eps_abs"]) == 0.0 and float(merged["eps_rel"]) == 0.0:
            raise ValueError(
                "solver_options for 'osqp': eps_abs and eps_rel must not both be 0, got "
                f"eps_abs={merged['eps_abs']!r}, eps_rel={merged['eps_rel']!r}"
            )
    if solver == "cvxpy" and "solver" in out:
        name = out["solver"]
        installed = importlib.import_module("cvxpy").installed_solvers()
        if not isinstance(name, str) or name.upper() not in installed:
            raise ValueError(
                f"solver_options['solver'] for 'cvxpy' must be an installed cvxpy solver "
                f"({', '.join(installed)}), got {name!r}"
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


@dataclass(frozen=True, eq=False)
class QPResult:
    """One QP solve.

    Attributes
    ----------
    primal : ndarray or None
        The primal solution z, in the QP's variable layout (``qp.layout.variables``);
        None if the backend returned nothing.
    dual : ndarray or None
        The dual solution, one multiplier per row of A (``qp.layout.rows``), in OSQP's
        convention (its ``y``), when the backend gives it (for warm starts).
    status : str
        The backend's status.
    success : bool
        True when the backend reports an optimum and the primal is finite.
    iterations : int
        Solver iterations (0 when not reported).
    solve_time : float
        Seconds spent in the backend.
    primal_residual, dual_residual : float
        As reported by the backend, NaN when not.
    objective : float
        ½ zᵀ P z + cᵀ z at the primal z (c the linear cost) as reported by the backend,
        NaN when not.
    accurate : bool
        False when the backend stopped short of its tolerances but within the looser ones
        it reports as a solution (OSQP's "solved inaccurate": at its iteration cap, the
        residuals within 10 times ``eps_abs``/``eps_rel``); ``success`` is True then. The
        CEC decides what an inaccurate solution may be used for
        (``CECSettings.accept_inaccurate``).
    """

    primal: NDArray[np.float64] | None
    dual: NDArray[np.float64] | None
    status: str
    success: bool
    iterations: int
    solve_time: float
    primal_residual: float = float("nan")
    dual_residual: float = float("nan")
    objective: float = float("nan")
    accurate: bool = True


class Backend:
    """Interface of a QP backend; :meth:`solve` solves the QP as last updated.

    A backend object can be given to ``mpc.CEC(solver=...)`` instead of a name; the CEC
    calls :meth:`reset` with its freshly built QP before every run.
    """

    name: str = "backend"

    def reset(self, qp: TrackingQP) -> None:
        """Forget everything from previous solves and set up on ``qp`` (default: nothing)."""

    def limit_iterations(self, limit: int | None) -> None:
        """Cap the iterations of the following solves at ``limit`` (None: the backend's own).

        The CEC shares its iteration budget per step between the SQP iterations with
        this. Default: ignored (a backend without an iteration count).
        """

    def solve(
        self,
        qp: TrackingQP,
        warm_primal: NDArray[np.float64] | None = None,
        warm_dual: NDArray[np.float64] | None = None,
    ) -> QPResult:  # pragma: no cover - interface
        """Solve ``qp``, warm-started from ``warm_primal`` and ``warm_dual`` when given.

        The CEC passes both positionally, in the layouts of :class:`QPResult`.
        """
        raise NotImplementedError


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

    def __init__(self, qp: TrackingQP, **settings: Any) -> None:
        if osqp is None:  # pragma: no cover
            raise SolverNotFound("osqp", available_solvers())
        self.settings = {**OSQP_SETTINGS, **settings}
        self._solved = int(osqp.SolverStatus.OSQP_SOLVED)
        self._inaccurate = int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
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
        self._direct = solver if all(hasattr(solver, n) for n in _OSQP_DIRECT) else None
        self._lower = np.empty(qp.layout.n_rows)
        self._upper = np.empty(qp.layout.n_rows)
        self._max_iter = int(self.settings["max_iter"])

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


class QpsolversBackend(Backend):
    """Any solver of qpsolvers, on the same QP converted to qpsolvers' form.

    Parameters
    ----------
    qp : TrackingQP
        The QP (only its structure is read here).
    name : str
        A name in ``qpsolvers.available_solvers``.
    **options
        Passed to ``qpsolvers.solve_problem`` (solver-specific settings).
    """

    def __init__(self, qp: TrackingQP, name: str, **options: Any) -> None:
        if qpsolvers is None or name not in qpsolvers.available_solvers:
            raise SolverNotFound(name, available_solvers())
        self.name = name
        self.options = options
        self.dense = name not in qpsolvers.sparse_solvers
        var, row = qp.layout.variables, qp.layout.rows
        # the input and slack rows become variable bounds (the input rows are in the
        # order of the controls), the obstacle and box rows inequalities, the dynamics
        # rows equalities
        self.lb = np.full(qp.layout.n_variables, -np.inf)
        self.ub = np.full(qp.layout.n_variables, np.inf)
        self.lb[var.controls.slice] = qp.lower[row.inputs.slice]
        self.ub[var.controls.slice] = qp.upper[row.inputs.slice]
        self.lb[var.slacks.slice] = 0.0
        ineq = np.r_[row.obstacles.indices().ravel(), row.box.indices().ravel()]
        self._lower_rows = ineq[np.isfinite(qp.lower[ineq])]  # a z >= lo  ->  -a z <= -lo
        self._upper_rows = ineq[np.isfinite(qp.upper[ineq])]  # a z <= up
        self._eq_rows = row.dynamics.indices().ravel()

    def problem(self, qp: TrackingQP):
        """The QP as a ``qpsolvers.Problem`` at its current values."""
        if self.dense:
            A = qp.A.toarray()
            G = np.vstack([-A[self._lower_rows], A[self._upper_rows]])
            Aeq = A[self._eq_rows]
            P = qp.P_full.toarray()
        else:
            A = qp.A.tocsr()
            G = sp.vstack([-A[self._lower_rows], A[self._upper_rows]], format="csc")
            Aeq = A[self._eq_rows].tocsc()
            P = qp.P_full
        h = np.r_[-qp.lower[self._lower_rows], qp.upper[self._upper_rows]]
        b = qp.lower[self._eq_rows]
        return qpsolvers.Problem(P, qp.linear_cost.copy(), G, h, Aeq, b, self.lb, self.ub)

    def solve(self, qp, warm_primal=None, warm_dual=None) -> QPResult:
        """Build the qpsolvers problem and solve it, warm-started from ``warm_primal``.

        qpsolvers' own duals (its ``y`` for the equalities, ``z`` for the inequalities,
        ``z_box`` for the bounds) are in another convention and not returned.
        """
        t0 = time.perf_counter()
        try:
            sol = qpsolvers.solve_problem(
                self.problem(qp), solver=self.name, initvals=warm_primal, **self.options
            )
        except Exception as exc:  # a backend crash must not crash the run
            return QPResult(None, None, f"error: {exc}", False, 0, time.perf_counter() - t0)
        elapsed = time.perf_counter() - t0
        primal = None if sol.x is None else np.asarray(sol.x, dtype=float)
        found = bool(sol.found) and primal is not None and bool(np.all(np.isfinite(primal)))
        return QPResult(
            primal=primal,
            dual=None,
            status="solved" if found else "failed",
            success=found,
            iterations=0,
            solve_time=elapsed,
            primal_residual=_safe(sol.primal_residual) if found else float("nan"),
            dual_residual=_safe(sol.dual_residual) if found else float("nan"),
        )


def _safe(fn) -> float:
    try:
        return float(fn())
    except Exception:  # pragma: no cover - residuals need all of the solution's fields
        return float("nan")


class CvxpyBackend(Backend):
    """The readable reference: the same QP written in cvxpy, compiled once.

    Parameters
    ----------
    qp : TrackingQP
        The QP (weights, limits, margins are read here; the linearisation, references
        and half-spaces become cvxpy parameters set at every solve).
    solver : str, optional
        The cvxpy solver ("CLARABEL" by default when installed).
    **options
        Passed to ``cvxpy.Problem.solve``.
    """

    name = "cvxpy"

    def __init__(self, qp: TrackingQP, solver: str | None = None, **options: Any) -> None:
        if not _HAVE_CVXPY:  # pragma: no cover
            raise SolverNotFound("cvxpy", available_solvers())
        self.cp = cp = importlib.import_module("cvxpy")
        if solver is None:
            solver = "CLARABEL" if "CLARABEL" in cp.installed_solvers() else None
        self.solver = solver
        self.options = options
        N, n_o = qp.horizon, qp.n_obstacles
        self.U = U = cp.Variable((N, 2), name="u")  # u_0 ... u_{N-1}
        self.X = X = cp.Variable((N, 3), name="x")  # x_1 ... x_N
        self.S = S = cp.Variable(N, name="s")  # slacks of x_1 ... x_N
        self.A_t = [cp.Parameter((3, 3), name=f"A_{t}") for t in range(N)]
        self.B_t = [cp.Parameter((3, 2), name=f"B_{t}") for t in range(N)]
        self.d_t = cp.Parameter((N, 3), name="d")  # c_t, plus A_0 x_0 at t = 0
        self.ref = cp.Parameter((N, 3), name="ref")
        self.normal = [cp.Parameter((N, 2), name=f"n_{j}") for j in range(n_o)]
        self.offset = cp.Parameter((N, n_o), name="offset") if n_o else None

        LQ = np.linalg.cholesky(qp.Q).T  # Q = LQᵀ LQ: keeps the problem DPP
        cost = 0
        for t in range(N):
            cost += qp.stage_weights[t] * cp.quad_form(U[t], qp.R)
            err = X[t, :2] - self.ref[t, :2]
            cost += qp.state_weights[t] * cp.sum_squares(LQ @ err)  # errᵀ Q err
            cost += qp.state_weights[t] * qp.q_heading * cp.square(X[t, 2] - self.ref[t, 2])
        scale = qp.slack_weights / qp.slack_penalty  # heavier first step
        cost += qp.slack_weights @ S + 0.5 * qp.slack_quadratic * cp.sum_squares(
            cp.multiply(np.sqrt(scale), S)
        )

        cons = [X[0] == self.B_t[0] @ U[0] + self.d_t[0]]
        for t in range(1, N):
            cons.append(X[t] == self.A_t[t] @ X[t - 1] + self.B_t[t] @ U[t] + self.d_t[t])
        cons += [
            U[:, 0] >= qp.v_range[0],
            U[:, 0] <= qp.v_range[1],
            U[:, 1] >= qp.w_range[0],
            U[:, 1] <= qp.w_range[1],
            S >= 0,
        ]
        self.margins = m = cp.Parameter(N, name="margins")
        for j in range(n_o):
            lhs = cp.sum(cp.multiply(self.normal[j], X[:, :2]), axis=1)
            cons.append(lhs + S >= self.offset[:, j] + m)
        xmin, xmax, ymin, ymax = qp.bounds
        cons += [
            X[:, 0] + S >= xmin + m,
            X[:, 0] - S <= xmax - m,
            X[:, 1] + S >= ymin + m,
            X[:, 1] - S <= ymax - m,
        ]
        self.problem = cp.Problem(cp.Minimize(cost), cons)

    def _set_parameters(self, qp: TrackingQP) -> None:
        A, B, c = qp.dynamics()
        d = c.copy()
        d[0] += A[0] @ qp.x0
        for t in range(qp.horizon):
            self.A_t[t].value = A[t]
            self.B_t[t].value = B[t]
        self.d_t.value = d
        self.ref.value = qp.references
        for j, param in enumerate(self.normal):
            param.value = qp.normals[:, j, :]
        if self.offset is not None:
            self.offset.value = qp.offsets
        self.margins.value = qp.margins

    def solve(self, qp, warm_primal=None, warm_dual=None) -> QPResult:
        """Set the parameters from the QP's last update and solve (no warm start)."""
        t0 = time.perf_counter()
        try:  # setting a parameter to NaN raises too
            self._set_parameters(qp)
            self.problem.solve(solver=self.solver, **self.options)
        except Exception as exc:  # cvxpy.SolverError and friends
            return QPResult(None, None, f"error: {exc}", False, 0, time.perf_counter() - t0)
        elapsed = time.perf_counter() - t0
        status = str(self.problem.status)
        if self.U.value is None:
            return QPResult(None, None, status, False, 0, elapsed)
        z = qp.pack(self.U.value, self.X.value, self.S.value)
        success = status == self.cp.OPTIMAL and bool(np.all(np.isfinite(z)))
        stats = self.problem.solver_stats
        iters = int(stats.num_iters) if stats is not None and stats.num_iters else 0
        return QPResult(z, None, status, success, iters, elapsed)


def available_solvers() -> list[str]:
    """Names accepted by ``CEC(solver=...)`` on this machine, sorted.

    ``"osqp"`` (the fast path), ``"cvxpy"`` when cvxpy is installed, and every solver
    qpsolvers finds installed.
    """
    names = set()
    if osqp is not None:
        names.add("osqp")
    if _HAVE_CVXPY:
        names.add("cvxpy")
    if qpsolvers is not None:
        names.update(qpsolvers.available_solvers)
    return sorted(names)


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
