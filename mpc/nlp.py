"""The seed's method as a reference baseline: the full nonlinear receding-horizon CEC on IPOPT.

At every step :class:`NLP` solves the deterministic finite-horizon problem of the seed
document (§III.A) without any approximation: the unicycle model as equality constraints
(multiple shooting), the discounted stage cost
``Σ γ^t (p̃ᵀ Q p̃ + q (1 − cos θ̃)² + uᵀ R u)`` plus a terminal cost, hard obstacle
constraints ``‖p_t − c‖² >= (r + margin)²``, position bounds and input bounds. The problem
is built once with CasADi (``nlpsol`` over ``SX`` expressions, parameters for the current
state and the reference window); each step only sets parameter values and bounds and
warm-starts IPOPT from the shifted previous solution.

CasADi is the optional extra ``nlp``: ``pip install safe-tracking[nlp]``. It is imported
when an :class:`NLP` is built, not when this module is imported.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.model import step, wrap_angle
from sim.scenario import Scenario, course
from sim.validation import check_int, check_number, check_weight_matrix

__all__ = ["NLP", "NLPPlan"]

_INSTALL_HINT = "pip install safe-tracking[nlp]"
_SUCCESS = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})
# How far inside its current clearance a constraint is relaxed when noise has pushed the
# robot into the margin (so that the problem stays feasible), in metres.
_RELAX = 1e-3


def _import_casadi():
    try:
        import casadi
    except ImportError as exc:  # pragma: no cover - exercised only without casadi
        raise ImportError(
            f"mpc.NLP needs CasADi (with IPOPT), which is not installed: {_INSTALL_HINT}"
        ) from exc
    return casadi


def _margins(value, horizon: int) -> NDArray[np.float64]:
    if np.ndim(value) == 0:
        return np.full(horizon, check_number("margin", value, 0.0))
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"margin must be a number or {horizon} numbers, got {value!r}") from None
    if arr.shape != (horizon,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(
            f"margin must be a number >= 0 or an array of shape ({horizon},) (one per "
            f"predicted step) of finite numbers >= 0, got {np.asarray(value).tolist()}"
        )
    return arr


@dataclass
class NLPPlan:
    """The last step's plan and what the solver said about it.

    Attributes
    ----------
    k : int
        The step the plan was made at (-1 before the first call).
    states : ndarray, shape (horizon + 1, 3)
        Predicted states x_k ... x_{k+T} (headings unwrapped along the horizon).
    controls : ndarray, shape (horizon, 2)
        Planned controls u_k ... u_{k+T-1}; ``controls[0]`` was applied.
    status : str
        IPOPT's return status (e.g. ``"Solve_Succeeded"``), or ``"not solved"``.
    success : bool
        Whether IPOPT converged (``Solve_Succeeded`` or ``Solved_To_Acceptable_Level``).
    iterations : int
        IPOPT iterations.
    solve_time : float
        Seconds spent in the solver call.
    cost : float
        The optimal objective (nan if the solve failed).
    fallback : str or None
        None if the fresh solution was applied, ``"shifted"`` if the shifted previous plan
        was, ``"stop"`` if the safe stop (v = 0, turning towards the reference heading) was.
    """

    k: int = -1
    states: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    controls: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    status: str = "not solved"
    success: bool = False
    iterations: int = 0
    solve_time: float = 0.0
    cost: float = float("nan")
    fallback: str | None = None


class NLP:
    """The seed's CEC: full nonlinear receding-horizon control solved by IPOPT each step.

    Minimises over u_0 ... u_{T-1} (t counted from the current step k)::

        Σ_{t=0}^{T-1} γ^t (p̃_tᵀ Q p̃_t + q (1 − cos θ̃_t)² + u_tᵀ R u_t)
            + terminal · γ^T (p̃_Tᵀ Q p̃_T + q (1 − cos θ̃_T)²)

    with p̃_t = p_t − r_{k+t}, θ̃_t = θ_t − α_{k+t}, subject to the noise-free model
    x_{t+1} = step(x_t, u_t), x_0 the measured state, u_t in the scenario's limits,
    p_t (t = 1 ... T) inside the scenario's box shrunk by ``margin`` and
    ‖p_t − c‖² >= (r + margin)² for every obstacle (c, r). ``(1 − cos θ̃)²`` is 2π-periodic,
    so headings need no wrapping inside the problem.

    When noise has pushed the robot inside a margin, that constraint's radius (or box side)
    is relaxed to just inside the robot's current clearance — "get no closer than now" —
    which keeps the problem feasible (stopping satisfies it) while still pushing away.

    Parameters
    ----------
    scenario : Scenario, optional
        Reference, obstacles, limits and time step; :func:`sim.course` by default.
    horizon : int
        T, the number of planned controls (>= 1). Seed: 13.
    Q : array_like, (2, 2) or (2,)
        Position-error weight, symmetric positive definite. Seed: diag(0.8, 0.3).
    q : float
        Heading-error weight, > 0. Seed: 0.7.
    R : array_like, (2, 2) or (2,)
        Control weight, symmetric positive definite. Seed: diag(0.4, 0.1).
    gamma : float
        Discount in (0, 1]. Seed: 0.6.
    terminal : float
        Scale of the terminal cost (>= 0); 1 continues the discounted stage cost one more
        step (the seed leaves its terminal cost unspecified).
    margin : float or array_like, shape (horizon,)
        Clearance in metres kept from obstacles and the box (>= 0), one number or one per
        predicted step t = 1 ... T. Not a seed number: 0.15 m (about 3.7 σ of the course's
        per-step position noise). On the course the seed's cost makes the robot lag the
        reference, so the margin rarely binds (0, 0.1 and 0.15 give the same errors).
    heading_cost : {"seed", "quadratic"}
        ``"seed"``: q (1 − cos θ̃)², the seed's term. ``"quadratic"``: q θ̃², with the
        reference headings unwrapped along the horizon relative to the measured heading
        (the treatment of ``mpc.CEC``; for comparing the two on one problem).
    max_iter : int
        IPOPT iteration limit per step (>= 1).
    tol : float
        IPOPT convergence tolerance (> 0).

    Attributes
    ----------
    plan : NLPPlan
        The last step's plan, status, iterations and solve time.
    stats : dict
        Counters since the last :meth:`reset`: ``steps``, ``failures`` (IPOPT did not
        converge), ``shifted`` and ``stops`` (fallbacks used), ``iterations`` (total).

    Raises
    ------
    ValueError
        Naming the parameter and the value, for any invalid parameter.
    ImportError
        If CasADi is not installed (the message says ``pip install safe-tracking[nlp]``).

    Examples
    --------
    >>> import sim
    >>> from mpc.nlp import NLP
    >>> result = sim.simulate(NLP(sim.course()), sim.course(), seed=0)  # doctest: +SKIP
    """

    def __init__(
        self,
        scenario: Scenario | None = None,
        horizon: int = 13,
        Q: ArrayLike = (0.8, 0.3),
        q: float = 0.7,
        R: ArrayLike = (0.4, 0.1),
        gamma: float = 0.6,
        terminal: float = 1.0,
        margin: float | ArrayLike = 0.15,
        heading_cost: str = "seed",
        max_iter: int = 100,
        tol: float = 1e-6,
    ) -> None:
        scenario = course() if scenario is None else scenario
        if not isinstance(scenario, Scenario):
            raise TypeError(f"scenario must be a sim.Scenario, got {type(scenario).__name__}")
        self.scenario = scenario
        self.horizon = check_int("horizon", horizon, 1)
        self.Q = check_weight_matrix("Q", Q)
        self.q = check_number("q", q, 0.0, low_open=True)
        self.R = check_weight_matrix("R", R)
        self.gamma = check_number("gamma", gamma, 0.0, 1.0, low_open=True)
        self.terminal = check_number("terminal", terminal, 0.0)
        self.margins = _margins(margin, self.horizon)
        self.margin = float(self.margins.min())
        if heading_cost not in ("seed", "quadratic"):
            raise ValueError(f"heading_cost must be 'seed' or 'quadratic', got {heading_cost!r}")
        self.heading_cost = heading_cost
        self.max_iter = check_int("max_iter", max_iter, 1)
        self.tol = check_number("tol", tol, 0.0, low_open=True)
        self._build()
        self.reset()

    # ------------------------------------------------------------------ set-up (once)
    def _build(self) -> None:
        ca = _import_casadi()
        T, dt = self.horizon, self.scenario.dt
        obstacles = self.scenario.obstacles
        U = ca.SX.sym("U", 2, T)
        X = ca.SX.sym("X", 3, T)  # x_1 ... x_T
        x0 = ca.SX.sym("x0", 3)
        ref = ca.SX.sym("ref", 3, T + 1)  # r_k ... r_{k+T}
        Q, R = ca.DM(self.Q), ca.DM(self.R)

        def state_cost(x, r):
            dp = x[:2] - r[:2]
            if self.heading_cost == "seed":
                heading = (1 - ca.cos(x[2] - r[2])) ** 2
            else:  # reference headings arrive unwrapped relative to the measured one
                heading = (x[2] - r[2]) ** 2
            return ca.mtimes([dp.T, Q, dp]) + self.q * heading

        cost = 0
        dynamics, clearances = [], []
        prev = x0
        for t in range(T):
            u = U[:, t]
            cost += self.gamma**t * (state_cost(prev, ref[:, t]) + ca.mtimes([u.T, R, u]))
            nxt = prev + dt * ca.vertcat(ca.cos(prev[2]) * u[0], ca.sin(prev[2]) * u[0], u[1])
            dynamics.append(X[:, t] - nxt)
            for c in obstacles:
                clearances.append((X[0, t] - c[0]) ** 2 + (X[1, t] - c[1]) ** 2)
            prev = X[:, t]
        cost += self.terminal * self.gamma**T * state_cost(prev, ref[:, T])

        # Decision vector: [u_0, x_1, u_1, x_2, ...] interleaved, constraints ordered alike.
        w = ca.vec(ca.vertcat(U, X))
        g = ca.vertcat(*dynamics, *clearances)
        nlp = {"x": w, "p": ca.vertcat(x0, ca.vec(ref)), "f": cost, "g": g}
        opts = {
            "print_time": False,
            "error_on_fail": False,
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "max_iter": self.max_iter,
                "tol": self.tol,
                "acceptable_tol": max(self.tol, 1e-4),
            },
        }
        self._solver = ca.nlpsol("seed_cec", "ipopt", nlp, opts)

        n_obs = len(obstacles)
        self._n_dyn = 3 * T
        self._lbg = np.zeros(3 * T + n_obs * T)
        self._ubg = np.concatenate([np.zeros(3 * T), np.full(n_obs * T, np.inf)])
        self._obstacle_radii = obstacles[:, 2] + self.margins[:, None]  # (T, n_obs)
        lo = np.array([self.scenario.v_range[0], self.scenario.w_range[0]])
        hi = np.array([self.scenario.v_range[1], self.scenario.w_range[1]])
        self._u_lo, self._u_hi = lo, hi
        xmin, xmax, ymin, ymax = self.scenario.bounds
        self._box_lo = np.array([xmin, ymin]) + self.margins[:, None]  # (T, 2)
        self._box_hi = np.array([xmax, ymax]) - self.margins[:, None]
        self._offsets = np.arange(T + 1)

    def reset(self) -> None:
        """Forget the previous plan (called by :func:`sim.simulate` before a run)."""
        self.plan = NLPPlan()
        self._last_good: NLPPlan | None = None
        self._age = 0  # steps since self._last_good was planned
        self.stats = {"steps": 0, "failures": 0, "shifted": 0, "stops": 0, "iterations": 0}

    # ------------------------------------------------------------------ per step
    def _bounds(self, x: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
        T = self.horizon
        # Box, relaxed to just include the current position if noise pushed it out.
        box_lo = np.minimum(self._box_lo, x[:2] - _RELAX)
        box_hi = np.maximum(self._box_hi, x[:2] + _RELAX)
        free = np.full((T, 1), np.inf)
        lbx = np.hstack([np.tile(self._u_lo, (T, 1)), box_lo, -free]).ravel()
        ubx = np.hstack([np.tile(self._u_hi, (T, 1)), box_hi, free]).ravel()
        lbg = self._lbg.copy()
        obstacles = self.scenario.obstacles
        if len(obstacles):
            dist = np.linalg.norm(x[:2] - obstacles[:, :2], axis=1)
            radius = np.minimum(self._obstacle_radii, np.maximum(dist - _RELAX, 0.0))
            lbg[self._n_dyn :] = (radius**2).ravel()
        return lbx, ubx, lbg

    def _initial_guess(self, x: NDArray[np.float64], refs: NDArray[np.float64]) -> NDArray:
        prev = self._last_good
        if prev is not None and self._age < self.horizon:
            a = self._age + 1  # shift by the steps elapsed since that plan
            u_tail = np.repeat(prev.controls[-1:], a, axis=0)
            controls = np.concatenate([prev.controls[a:], u_tail])
            full = [prev.states[a:]]  # predicted x_{k'} ... x_{k+T}, k' the current step
            last = prev.states[-1]
            for u in u_tail:  # a <= horizon: roll the held last control forward
                last = step(last, u, self.scenario.dt)
                full.append(last[None])
            full = np.concatenate(full)
            full[:, 2] = np.unwrap(full[:, 2])
            # Align the guess's headings with the measured one (2π multiples only).
            full[:, 2] += 2 * np.pi * np.round((x[2] - full[0, 2]) / (2 * np.pi))
            states = full[1:]
        else:
            controls = np.tile(0.5 * (self._u_lo + self._u_hi), (self.horizon, 1))
            states = refs[1:].copy()
            heads = np.unwrap(np.concatenate([[x[2]], states[:, 2]]))
            states[:, 2] = heads[1:]
        return np.concatenate([controls, states], axis=1).ravel()

    def _safe_stop(self, k: int, x: NDArray[np.float64]) -> NDArray[np.float64]:
        turn = float(wrap_angle(self.scenario.references(k)[2] - x[2]))
        return self.scenario.clip_control(np.array([0.0, turn if np.isfinite(turn) else 0.0]))

    def __call__(self, k: int, x: ArrayLike) -> NDArray[np.float64]:
        """The control for step ``k`` at state ``x``: shape (2,), finite, within limits."""
        x = np.asarray(x, dtype=float)
        if x.shape != (3,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x must be 3 finite numbers, got {x!r}")
        T = self.horizon
        refs = self.scenario.references(k + self._offsets)
        if self.heading_cost == "quadratic":
            first = x[2] + wrap_angle(refs[0, 2] - x[2])
            steps = wrap_angle(np.diff(refs[:, 2]))
            refs[:, 2] = first + np.concatenate([[0.0], np.cumsum(steps)])
        lbx, ubx, lbg = self._bounds(x)
        w0 = self._initial_guess(x, refs)
        t0 = time.perf_counter()
        try:  # a CasADi or IPOPT exception is a failed solve, like a non-convergence
            sol = self._solver(
                x0=w0,
                p=np.concatenate([x, refs.ravel()]),
                lbx=lbx,
                ubx=ubx,
                lbg=lbg,
                ubg=self._ubg,
            )
            st = self._solver.stats()
            status = str(st.get("return_status", "unknown"))
            iterations = int(st.get("iter_count", 0))
            w = np.asarray(sol["x"], dtype=float).ravel()
            objective = float(sol["f"])
        except Exception as exc:
            status, iterations = f"error: {type(exc).__name__}: {exc}", 0
            w, objective = np.full(5 * T, np.nan), float("nan")
        solve_time = time.perf_counter() - t0
        success = status in _SUCCESS and w.shape == (5 * T,) and bool(np.all(np.isfinite(w)))
        self.stats["steps"] += 1
        self.stats["iterations"] += iterations
        if success:
            wz = w.reshape(T, 5)
            controls = np.clip(wz[:, :2], self._u_lo, self._u_hi)  # IPOPT's bound slack only
            states = np.concatenate([x[None], wz[:, 2:]])
            plan = NLPPlan(
                k, states, controls, status, True, iterations, solve_time, objective, None
            )
            self._last_good, self._age = plan, 0
            self.plan = plan
            return self._guard(controls[0].copy())

        self.stats["failures"] += 1
        self._age += 1
        prev = self._last_good
        if prev is not None and self._age < T:
            self.stats["shifted"] += 1
            u = prev.controls[self._age].copy()
            fallback = "shifted"
        else:
            self.stats["stops"] += 1
            u = self._safe_stop(k, x)
            fallback = "stop"
        self.plan = NLPPlan(
            k,
            np.zeros((0, 3)) if prev is None else prev.states[self._age :],
            np.zeros((0, 2)) if prev is None else prev.controls[self._age :],
            status,
            False,
            iterations,
            solve_time,
            float("nan"),
            fallback,
        )
        return self._guard(u)

    def _guard(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """The last guard: a finite control within the limits, whatever went before."""
        if not np.all(np.isfinite(u)):
            self.stats["stops"] += 1
            u = np.zeros(2)
        return np.clip(u, self._u_lo, self._u_hi)

    def __repr__(self) -> str:
        return (
            f"NLP(scenario={self.scenario.name!r}, horizon={self.horizon}, "
            f"Q={np.diag(self.Q).tolist()}, q={self.q}, R={np.diag(self.R).tolist()}, "
            f"gamma={self.gamma}, terminal={self.terminal}, margin={self.margins.tolist()}, "
            f"heading_cost={self.heading_cost!r})"
        )
