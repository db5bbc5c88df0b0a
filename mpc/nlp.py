"""The seed's method as a reference baseline: the full nonlinear receding-horizon CEC on IPOPT.

At every step :class:`NLP` solves a deterministic finite-horizon problem without any
approximation: the unicycle model as equality constraints (multiple shooting), the
discounted stage cost of the seed document (§III.A) on the time indexing of
:class:`mpc.CEC`, hard obstacle constraints ``‖p_t − c‖² >= (r + m_t)²``, position bounds
and input bounds. The problem is built once with CasADi (``nlpsol`` over ``SX``
expressions, parameters for the current state and the reference window); each step only
sets parameter values and bounds and warm-starts IPOPT from the shifted previous solution.

Its settings are one validated object, :class:`NLPSettings`, with the seed's defaults; the
fields it shares with :class:`mpc.CECSettings` mean the same, so
``NLP(scenario, settings=cec.settings)`` poses the problem of ``cec``.

CasADi is the optional extra ``nlp``: ``pip install safe-tracking[nlp]``. It is imported
when an :class:`NLP` is built, not when this module is imported.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc.linearize import unwrap_headings
from mpc.settings import CECSettings, CostSettings, Grouped, SafetySettings
from mpc.window import ReferenceWindow
from sim.model import step, wrap_angle
from sim.safety.backoff import first_backoff, noise_margins
from sim.scenario import Scenario, course
from sim.simulate import check_state
from sim.validation import check_instance, check_int, check_number

__all__ = ["NLP", "NLPPlan", "NLPSettings"]

_INSTALL_HINT = "pip install safe-tracking[nlp]"
_SUCCESS = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})


@contextlib.contextmanager
def _keep_interrupts() -> Iterator[None]:
    """Raise :class:`KeyboardInterrupt` after the block when a SIGINT (Ctrl-C) came in it.

    CasADi runs Python's SIGINT handler while IPOPT iterates and takes the
    ``KeyboardInterrupt`` it raises for a failed solve (its status
    ``NonIpopt_Exception_Thrown``, or an error of its own): the run would go on. The
    handler in force is wrapped for the block to note the signal (in the main thread, when
    it is a Python function: one the program ignores or leaves to the system is left alone).
    """
    previous = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or not callable(previous):
        yield
        return
    seen: list[int] = []

    def note(signum: int, frame: Any) -> Any:
        seen.append(signum)
        return previous(signum, frame)

    signal.signal(signal.SIGINT, note)
    try:
        yield
    except Exception:  # CasADi raising its own error for the interrupt
        if seen:
            raise KeyboardInterrupt from None
        raise
    finally:
        signal.signal(signal.SIGINT, previous)
    if seen:
        raise KeyboardInterrupt


# How far inside its current clearance a constraint is relaxed when noise has pushed the
# robot into the margin (so that the problem stays feasible), in metres.
_RELAX = 1e-3
_HEADING_COSTS = ("seed", "quadratic")


def _import_casadi():
    try:
        import casadi
    except ImportError as exc:  # pragma: no cover - exercised only without casadi
        raise ImportError(
            f"mpc.NLP needs CasADi (with IPOPT), which is not installed: {_INSTALL_HINT}"
        ) from exc
    return casadi


@dataclass(frozen=True, eq=False, init=False)
class NLPSettings(Grouped):
    """Everything :class:`NLP` is configured by, except the scenario; validated once.

    The defaults pose the seed's problem. The seed scores x_t with γ^t (Σ_t γ^t ℓ(x_t, u_t),
    Q = diag(0.8, 0.3), q = 0.7); :class:`NLP` scores x_{t+1} with γ^t, like
    :class:`mpc.CEC`, so the seed's state weights appear here multiplied by its γ = 0.6:
    Q = diag(0.48, 0.18), q = 0.42, the same problem (the objectives differ by the constant
    term of x_0). The seed's numbers themselves on this indexing, ``Q=(0.8, 0.3), q=0.7``,
    weigh the states 1/γ more: on the course they track more closely (error_trans 121.5
    against 167.5, seeds 0-4) and come closer to the obstacles.

    The groups ``cost`` (:class:`mpc.settings.CostSettings`) and ``safety``
    (:class:`mpc.settings.SafetySettings`) are :class:`mpc.CECSettings`' own, with the
    NLP's defaults below (the fields in :attr:`SHARED`); :meth:`from_cec` takes them from
    a CEC's settings. The others are the NLP's own. Every field is also a flat keyword
    and attribute (``NLPSettings(horizon=6)``, ``s.horizon``), as for the CEC.

    Attributes
    ----------
    horizon : int
        N >= 1, planned controls u_0 ... u_{N-1} (and predicted states x_1 ... x_N).
        Seed: 13.
    Q : array_like, (2, 2) or (2,)
        Position weight, symmetric positive definite. Default diag(0.48, 0.18): the
        seed's diag(0.8, 0.3) times γ (see above).
    q : float
        Heading weight, >= 0. Default 0.42: the seed's 0.7 times γ.
    R : array_like, (2, 2) or (2,)
        Control weight, symmetric positive definite. Seed: diag(0.4, 0.1).
    gamma : float
        Discount in (0, 1]. Seed: 0.6.
    terminal : float
        Multiplier of the last predicted state's weight, >= 0. Default 1: x_N weighs
        like the other states (the seed leaves its terminal cost unspecified; this is
        its sum continued one more step).
    margin : float or array_like, shape (horizon,)
        Clearance floor in metres, >= 0, to which the noise back-off below is added; one
        number (as in :class:`mpc.CECSettings`) or, for the NLP only, one per predicted
        step t = 1 ... N. Default 0.15 m (not a seed number: about 3.7 σ of the course's
        per-step position noise); with the default ``backoff=0`` and ``risk=None`` it is
        the whole clearance. On the course the seed's cost makes the robot lag the
        reference, so it rarely binds (0, 0.1 and 0.15 give the same errors).
    backoff : float
        κ >= 0, deviations of the later steps' spread √(σ_t² − σ_1²), as in
        :class:`mpc.CECSettings`. Default 0.
    backoff_steps : int or None
        σ_t grows over this many steps and then stays (None: over the whole horizon).
        Default None.
    risk : float or None
        Δ in (0, 1): the first step keeps κ₁ = Φ⁻¹(1 − Δ / ``risk_steps``) deviations
        (at most ``max_backoff``), the CEC's first back-off of a run (nothing of the
        budget spent yet). The NLP keeps no risk account: κ₁ stays that for the whole
        run. None (default): κ₁ = ``backoff``.
    risk_steps : int
        H >= 1, as in :class:`mpc.CECSettings`. Default 20.
    max_backoff : float
        Cap of κ₁, >= 0. Default 6.
    heading_cost : {"seed", "quadratic"}
        ``"seed"`` (default): q (1 − cos θ̃)², the seed's term. ``"quadratic"``: q θ̃²,
        with the reference headings unwrapped along the horizon relative to the measured
        heading (:func:`mpc.linearize.unwrap_headings`), the term of ``mpc.CEC``.
    max_iter : int
        IPOPT iteration limit per step, >= 1. Default 100.
    tol : float
        IPOPT convergence tolerance, > 0. Default 1e-6.

    Raises
    ------
    ValueError
        Naming the parameter and the value, for any invalid one.

    Examples
    --------
    >>> import mpc
    >>> mpc.NLPSettings().horizon
    13
    >>> s = mpc.NLPSettings.from_cec(mpc.CECSettings())
    >>> s.horizon, s.gamma, s.heading_cost
    (9, 0.9, 'quadratic')
    """

    GROUPS: ClassVar[dict[str, type]] = {"cost": CostSettings, "safety": SafetySettings}
    DEFAULTS: ClassVar[dict[str, dict[str, Any]]] = {
        "cost": {
            "horizon": 13,
            "Q": (0.48, 0.18),
            "q": 0.42,
            "R": (0.4, 0.1),
            "gamma": 0.6,
            "terminal": 1.0,
        },
        "safety": {
            "margin": 0.15,
            "backoff": 0.0,
            "backoff_steps": None,
            "risk": None,
            "risk_steps": 20,
            "max_backoff": 6.0,
        },
    }
    #: The fields that :class:`mpc.CECSettings` has with the same meaning (its groups
    #: ``cost`` and ``safety``).
    SHARED: ClassVar[tuple[str, ...]] = (
        "horizon", "Q", "q", "R", "gamma", "terminal", "margin", "backoff",
        "backoff_steps", "risk", "risk_steps", "max_backoff",
    )  # fmt: skip

    cost: CostSettings
    safety: SafetySettings
    heading_cost: str = "seed"
    max_iter: int = 100
    tol: float = 1e-6

    def __post_init__(self) -> None:
        margin, horizon = self.safety.margin, self.cost.horizon
        if horizon is None:
            raise ValueError(
                "horizon must be an int in [1, 1000] for the NLP (it does not choose one "
                "per scenario as the CEC does), got None"
            )
        if np.ndim(margin) != 0 and np.shape(margin) != (horizon,):
            raise ValueError(
                f"margin must be a number >= 0 or an array of shape ({horizon},) (one per "
                f"predicted step) of finite numbers >= 0, got {np.asarray(margin).tolist()}"
            )
        if self.heading_cost not in _HEADING_COSTS:
            raise ValueError(
                f"heading_cost must be 'seed' or 'quadratic', got {self.heading_cost!r}"
            )
        put = object.__setattr__
        put(self, "max_iter", check_int("max_iter", self.max_iter, 1))
        put(self, "tol", check_number("tol", self.tol, 0.0, low_open=True))

    @classmethod
    def from_cec(cls, settings: CECSettings, **changes: Any) -> NLPSettings:
        """The NLP posing the CEC's problem: ``settings``' shared fields, quadratic heading.

        A CEC's ``horizon=None`` (chosen per scenario) becomes its first
        ``horizon_candidates`` (9 by default): the NLP does not choose one.

        ``changes`` (any field, e.g. ``heading_cost="seed"`` or ``tol=1e-8``) are applied
        after; the CEC's other fields (SQP, slacks, solvers, escape check) have no
        counterpart and are left out.
        """
        if not isinstance(settings, CECSettings):
            raise TypeError(f"settings must be an mpc.CECSettings, got {settings!r}")
        cost = settings.cost
        if cost.horizon is None:  # the NLP does not choose: the CEC's first candidate
            cost = dataclasses.replace(cost, horizon=cost.horizon_candidates[0])
        shared = cls(cost=cost, safety=settings.safety, heading_cost="quadratic")
        return shared.replace(**changes)

    def margins(self, scenario: Scenario) -> NDArray[np.float64]:
        """m_t, t = 1 ... N: the clearance kept by the predicted positions in ``scenario``.

        ``m_t = margin + κ₁ σ_1 + backoff · √(σ_t² − σ_1²)``
        (:func:`sim.safety.backoff.noise_margins`, σ_t from the scenario's noise), with κ₁ the
        first back-off described under ``risk``: for the settings of a CEC, the CEC's
        back-off at the start of a run (``mpc.CEC(scenario, s).margins``).
        """
        kappa = first_backoff(self.risk, self.risk_steps, self.max_backoff, self.backoff)
        return noise_margins(
            self.horizon,
            scenario.noise_std,
            scenario.dt,
            max(abs(v) for v in scenario.v_range),
            margin=np.asarray(self.margin, dtype=float),
            backoff=self.backoff,
            backoff_steps=self.backoff_steps,
            first_backoff=kappa,
        )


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

    Minimises over u_0 ... u_{N-1} (t counted from the current step k, x_0 the measured
    state; the time indexing of :class:`mpc.CEC`)::

        Σ_{t=0}^{N-1} γ^t [ w_t ((p_{t+1} − r_{t+1})ᵀ Q (p_{t+1} − r_{t+1}) + q h(θ̃_{t+1}))
                            + u_tᵀ R u_t ]

    with r_t = r_{k+t} the reference, θ̃_t = θ_t − α_{k+t}, w_t = 1 for t < N − 1 and
    w_{N-1} = ``terminal`` (the last predicted state x_N), and h(θ̃) = (1 − cos θ̃)² (the
    seed's term, 2π-periodic, so headings need no wrapping) or θ̃² on reference headings
    unwrapped along the horizon (``heading_cost="quadratic"``, the CEC's term). The
    predicted state x_{t+1} is compared with the reference of the same time and weighed
    with γ^t, like the control u_t that leads to it. (The seed's document writes
    Σ γ^t ℓ(x_t, u_t), which scores x_t with γ^t; the defaults of :class:`NLPSettings`
    carry its state weights over, times γ, so they pose the seed's problem.)

    Subject to the noise-free model x_{t+1} = step(x_t, u_t), u_t in the scenario's
    limits, p_t (t = 1 ... N) inside the scenario's box shrunk by m_t and
    ‖p_t − c‖² >= (r + m_t)² for every obstacle (c, r), with the per-step clearances
    m_t = :meth:`NLPSettings.margins` (for a CEC's settings, the CEC's back-off at the
    start of a run). There are no slacks: the constraints are hard.

    When noise has pushed the robot inside a margin, that constraint's radius (or box side)
    is relaxed to just inside the robot's current clearance — "get no closer than now" —
    which keeps the problem feasible (stopping satisfies it) while still pushing away.

    Parameters
    ----------
    scenario : Scenario, optional
        Reference, obstacles, limits and time step; :func:`sim.course` by default.
    settings : NLPSettings or mpc.CECSettings, optional
        The weights, horizon, clearances and IPOPT options (:class:`NLPSettings`, whose
        docstring explains every default: the seed's); the defaults when None. A
        :class:`mpc.CECSettings` poses that CEC's problem (:meth:`NLPSettings.from_cec`:
        its horizon, weights, discount, terminal multiplier, back-off, and the quadratic
        heading term).
    **overrides
        Any field of :class:`NLPSettings` by keyword (``horizon=6``,
        ``heading_cost="seed"``, ``max_iter=50``), overriding ``settings``.

    Attributes
    ----------
    settings : NLPSettings
        What the controller was built with.
    margins : ndarray, shape (horizon,)
        m_t, t = 1 ... N, the clearances of the predicted positions.
    plan : NLPPlan
        The last step's plan, status, iterations and solve time.
    nlpsol : casadi.Function
        The CasADi solver called at every step with ``x0``, ``p``, ``lbx``, ``ubx``,
        ``lbg``, ``ubg`` (and its ``stats()`` read after); any callable with those
        keywords and a ``stats()`` method may replace it (a testing seam: faults).
    stats : dict
        Counters since the last :meth:`reset`: ``steps``, ``failures`` (IPOPT did not
        converge), ``shifted`` and ``stops`` (fallbacks used), ``iterations`` (total).

    Raises
    ------
    ValueError
        Naming the parameter and the value, for any invalid parameter, and for a scenario
        with moving obstacles (not supported by the NLP: use ``mpc.CEC``).
    TypeError
        For a scenario that is not a :class:`sim.Scenario`, settings of another type, or
        an unknown keyword (naming it).
    ImportError
        If CasADi is not installed (the message says ``pip install safe-tracking[nlp]``).

    Examples
    --------
    >>> import mpc, sim
    >>> seed = mpc.NLP(sim.course())  # doctest: +SKIP
    >>> matched = mpc.NLP(sim.course(), settings=mpc.CEC(sim.course()).settings)  # doctest: +SKIP
    >>> result = sim.simulate(seed, sim.course(), seed=0)  # doctest: +SKIP
    """

    def __init__(
        self,
        scenario: Scenario | None = None,
        settings: NLPSettings | CECSettings | None = None,
        **overrides: Any,
    ) -> None:
        scenario = course() if scenario is None else scenario
        check_instance("scenario", scenario, Scenario, "a sim.Scenario")
        if scenario.moving_obstacles:
            raise ValueError(
                f"scenario {scenario.name!r} has {len(scenario.moving_obstacles)} moving "
                "obstacles, which mpc.NLP does not support (its constraints are the static "
                "discs); use mpc.CEC, which plans against them"
            )
        if settings is None:
            settings = NLPSettings()
        elif isinstance(settings, CECSettings):
            settings = NLPSettings.from_cec(settings)
        elif not isinstance(settings, NLPSettings):
            raise TypeError(
                f"settings must be an mpc.NLPSettings or an mpc.CECSettings, got {settings!r}"
            )
        settings = settings.replace(**overrides)
        self.settings = settings
        self.scenario = scenario
        self.margins = settings.margins(scenario)
        #: the steps k the controller may be called at (the reference it reads validated)
        self.window = ReferenceWindow(scenario, self.horizon)
        self._build()
        self.reset()

    def identity(self) -> dict[str, Any]:
        """What identifies this controller's behaviour, for certification records.

        The cost and the NLP's own settings flat, ``margin``, the clearances ``margins``
        and the fresh controller's ``stats`` (all 0): the keys and values
        :func:`sim.certify.controller_settings` read from the NLP's attributes before the
        settings were grouped. Depends on the settings and the scenario only.
        """
        s = self.settings
        out: dict[str, Any] = {n: getattr(s, n) for n in _IDENTITY}
        out["margins"] = self.margins
        out["stats"] = {"steps": 0, "failures": 0, "shifted": 0, "stops": 0, "iterations": 0}
        return out

    # ------------------------------------------------------------------ set-up (once)
    def _build(self) -> None:
        ca = _import_casadi()
        T, dt = self.horizon, self.scenario.dt
        obstacles = self.scenario.obstacles
        U = ca.SX.sym("U", 2, T)  # u_0 ... u_{T-1}
        X = ca.SX.sym("X", 3, T)  # x_1 ... x_T
        x0 = ca.SX.sym("x0", 3)
        ref = ca.SX.sym("ref", 3, T)  # r_{k+1} ... r_{k+T}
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
            nxt = prev + dt * ca.vertcat(ca.cos(prev[2]) * u[0], ca.sin(prev[2]) * u[0], u[1])
            dynamics.append(X[:, t] - nxt)
            for c in obstacles:
                clearances.append((X[0, t] - c[0]) ** 2 + (X[1, t] - c[1]) ** 2)
            weight = self.terminal if t == T - 1 else 1.0
            state = weight * state_cost(X[:, t], ref[:, t])  # x_{t+1} against r_{k+t+1}
            cost += self.gamma**t * (state + ca.mtimes([u.T, R, u]))
            prev = X[:, t]

        # Decision vector: [u_0, x_1, u_1, x_2, ...] interleaved, constraints ordered alike.
        decision = ca.vec(ca.vertcat(U, X))
        g = ca.vertcat(*dynamics, *clearances)
        nlp = {"x": decision, "p": ca.vertcat(x0, ca.vec(ref)), "f": cost, "g": g}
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
        self.nlpsol = ca.nlpsol("seed_cec", "ipopt", nlp, opts)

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
        self._offsets = np.arange(1, T + 1)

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

    def initial_guess(self, x: NDArray[np.float64], refs: NDArray[np.float64]) -> NDArray:
        """IPOPT's start at state ``x``: the last good plan shifted to now, else ``refs``.

        The decision vector [u_0, x_1, u_1, x_2, ...] (5 N numbers); ``refs`` are
        r_{k+1} ... r_{k+N}, used only when there is no previous plan to shift.
        """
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
            states = refs.copy()
            states[:, 2] = unwrap_headings(x[2], states[:, 2])
        return np.concatenate([controls, states], axis=1).ravel()

    def _safe_stop(self, k: int, x: NDArray[np.float64]) -> NDArray[np.float64]:
        turn = float(wrap_angle(self.scenario.references(k)[2] - x[2]))
        return self.scenario.clip_control(np.array([0.0, turn if np.isfinite(turn) else 0.0]))

    def __call__(self, k: int, x: ArrayLike) -> NDArray[np.float64]:
        """The control for step ``k`` at state ``x``: shape (2,), finite, within limits."""
        x = check_state(x)
        k = self.window.check_step(k)
        T = self.horizon
        refs = self.scenario.references(k + self._offsets)  # r_{k+1} ... r_{k+T}
        if self.heading_cost == "quadratic":
            refs[:, 2] = unwrap_headings(x[2], refs[:, 2])
        lbx, ubx, lbg = self._bounds(x)
        w0 = self.initial_guess(x, refs)
        t0 = time.perf_counter()
        try:  # a CasADi or IPOPT exception is a failed solve, like a non-convergence
            with _keep_interrupts():  # but not Ctrl-C, which CasADi takes for one
                sol = self.nlpsol(
                    x0=w0,
                    p=np.concatenate([x, refs.ravel()]),
                    lbx=lbx,
                    ubx=ubx,
                    lbg=lbg,
                    ubg=self._ubg,
                )
            st = self.nlpsol.stats()
            status = str(st.get("return_status", "unknown"))
            iterations = int(st.get("iter_count", 0))
            decision = np.asarray(sol["x"], dtype=float).ravel()
            objective = float(sol["f"])
        except Exception as exc:
            status, iterations = f"error: {type(exc).__name__}: {exc}", 0
            decision, objective = np.full(5 * T, np.nan), float("nan")
        solve_time = time.perf_counter() - t0
        success = (
            status in _SUCCESS
            and decision.shape == (5 * T,)
            and bool(np.all(np.isfinite(decision)))
        )
        self.stats["steps"] += 1
        self.stats["iterations"] += iterations
        if success:
            blocks = decision.reshape(T, 5)
            controls = np.clip(blocks[:, :2], self._u_lo, self._u_hi)  # IPOPT's bound slack only
            states = np.concatenate([x[None], blocks[:, 2:]])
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
            f"gamma={self.gamma}, terminal={self.terminal}, margins={self.margins.tolist()}, "
            f"heading_cost={self.heading_cost!r})"
        )


#: The settings the NLP was identified by before they were grouped (see NLP.identity).
_IDENTITY = (
    "horizon", "Q", "q", "R", "gamma", "terminal", "margin", "heading_cost", "max_iter", "tol",
)  # fmt: skip


def _settings_property(name: str) -> property:
    def get(self: NLP) -> Any:
        return getattr(self.settings, name)

    return property(get, doc=f"``settings.{name}`` (read-only; see NLPSettings).")


# The settings fields as read-only attributes (``nlp.horizon``), from ``nlp.settings``.
for _name in NLPSettings.names():
    setattr(NLP, _name, _settings_property(_name))
del _name
