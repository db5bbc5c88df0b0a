"""The settings of :class:`mpc.CEC` and :class:`mpc.NLP`, grouped by concern.

Five frozen, validated groups, each one concern (as do-mpc's settings dataclasses or
acados' ``AcadosOcp`` options):

* :class:`CostSettings`: the horizon and the tracking cost (shared by CEC and NLP);
* :class:`SafetySettings`: the back-off and the risk budget (shared by CEC and NLP);
* :class:`SQPSettings`: the sequential QPs, their solver and its time budget (CEC);
* :class:`SlackSettings`: the soft constraints' penalties (CEC);
* :class:`EscapeSettings`: the escape check (CEC).

:class:`CECSettings` holds the five, :class:`mpc.NLPSettings` the two shared ones and its
own. Both also take and show every field flat: ``CECSettings(horizon=13)``,
``settings.horizon`` and ``settings.replace(horizon=13)`` are the same as going through
``settings.cost``. Why each default is what it is (the runs behind it) is in
``docs/design/``: ``backoff-and-risk.md``, ``escape.md``, ``latency-budget.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from mpc.backends import Backend, available_solvers, check_solver_options
from mpc.exceptions import SolverNotFound
from sim.safety import escape
from sim.validation import MAGNITUDE_LIMIT, check_int, check_number, check_weight_matrix

__all__ = [
    "MAX_HORIZON",
    "CECSettings",
    "CostSettings",
    "EscapeSettings",
    "Grouped",
    "SQPSettings",
    "SafetySettings",
    "SlackSettings",
]

#: Largest horizon accepted (the QP has 6 N variables and (10 + obstacles) N rows).
MAX_HORIZON = 1000

_put = object.__setattr__


def _margin(value: Any) -> float | np.ndarray:
    """A number >= 0, or a 1-D array of them (one per predicted step; the NLP's)."""
    if np.ndim(value) == 0:
        return check_number("margin", value, 0.0, limit=MAGNITUDE_LIMIT)
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"margin must be a number or one number per step, got {value!r}") from None
    if arr.ndim != 1 or not np.all(np.isfinite(arr)) or np.any((arr < 0) | (arr > MAGNITUDE_LIMIT)):
        raise ValueError(
            f"margin must be a number in [0, {MAGNITUDE_LIMIT:g}] or a 1-D array (one per "
            f"predicted step) of finite numbers in [0, {MAGNITUDE_LIMIT:g}], got "
            f"{np.asarray(value).tolist()}"
        )
    arr.flags.writeable = False
    return arr


def _candidates(value: Any) -> tuple[int, ...]:
    """A non-empty tuple of distinct horizons in [1, MAX_HORIZON] (``horizon_candidates``)."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise TypeError(f"horizon_candidates must be a sequence of ints, got {value!r}")
    out = tuple(check_int("horizon_candidates", h, 1, MAX_HORIZON) for h in value)
    if not out or len(set(out)) != len(out):
        raise ValueError(
            f"horizon_candidates must be one or more distinct horizons, got {list(out)}"
        )
    return out


@dataclass(frozen=True, eq=False)
class CostSettings:
    """The horizon and the tracking cost; see :class:`mpc.CEC` for the cost itself.

    Attributes
    ----------
    horizon : int or None
        N, predicted steps, in [1, :data:`MAX_HORIZON`]; None (the CEC's default): chosen
        per scenario from ``horizon_candidates`` by noise-free runs
        (:func:`mpc.horizon.choose_horizon`), and ``mpc.CEC(...).horizon`` is the one
        chosen. No fixed horizon tracks every scenario well: 9 steps (4.5 s on the course)
        track most best and fastest, 15 or 25 go round the clusters of obstacles 9 waits
        in front of (docs/design/horizon-choice.md). The runs use these settings' solver:
        with a slow one (cvxpy) building takes seconds; a horizon and a ``gap_backoff``
        set skip them (a horizon alone still has its gap cap chosen: two runs).
    horizon_candidates : tuple of int
        The horizons ``horizon=None`` chooses from, each in [1, :data:`MAX_HORIZON`]; the
        first unless a later one tracks clearly better. Default (9, 15, 25).
    Q : array_like, (2, 2) or (2,)
        Position weight (1/m²), symmetric positive definite. Default diag(1, 1): the
        course scores the position error.
    q : float
        Heading weight (1/rad²), >= 0. Default 0.01: the heading follows the position
        plan; larger lowers ``error_rot`` at some cost in ``error_trans``.
    R : array_like, (2, 2) or (2,)
        Control weight on (v, ω), symmetric positive definite. Default diag(0.01, 0.003):
        a light damping of the controls.
    gamma : float
        Discount per step, in (0, 1]. Default 0.9.
    terminal : float
        Multiplier of the last predicted state's weight, >= 0. Default 20: stands in for
        the tail beyond the short horizon.
    """

    horizon: int | None = None
    horizon_candidates: Any = (9, 15, 25)
    Q: Any = (1.0, 1.0)
    q: float = 0.01
    R: Any = (0.01, 0.003)
    gamma: float = 0.9
    terminal: float = 20.0

    def __post_init__(self) -> None:
        if self.horizon is not None:
            _put(self, "horizon", check_int("horizon", self.horizon, 1, MAX_HORIZON))
        _put(self, "horizon_candidates", _candidates(self.horizon_candidates))
        _put(self, "Q", check_weight_matrix("Q", self.Q))
        _put(self, "R", check_weight_matrix("R", self.R))
        _put(self, "q", check_number("q", self.q, 0.0, limit=MAGNITUDE_LIMIT))
        _put(self, "gamma", check_number("gamma", self.gamma, 0.0, 1.0, low_open=True))
        _put(self, "terminal", check_number("terminal", self.terminal, 0.0, limit=MAGNITUDE_LIMIT))


@dataclass(frozen=True, eq=False)
class SafetySettings:
    """The back-off m_t = margin + κ₁ σ_1 + κ_t · √(σ_t² − σ_1²) and the risk budget (κ_t:
    ``backoff``, or ``turn_backoff`` where the plan turns in place).

    Attributes
    ----------
    margin : float
        Clearance floor (m), >= 0, under every back-off. Default 0.002: five times the
        largest violation OSQP's tolerance allows here, so noise-free runs never touch an
        obstacle. (:class:`mpc.NLPSettings` also takes one per predicted step.)
    backoff : float
        κ (standard deviations) of the later steps' spread, >= 0. Default 2.5: the plan
        that must stop near an obstacle stops far enough from it (1.5 collided; 2.0 in
        1 of 7,300 course runs; docs/design/backoff-and-risk.md).
    backoff_steps : int or None
        σ_t grows over this many steps, then stays, >= 1 (None: the whole horizon).
        Default 6: about the time to turn round in place.
    risk : float or None
        Δ, the collision-probability budget of a run, in (0, 1). Default 1e-4: below what
        a 20,000-run certification can show (1.5e-4), and it tracks better than 1e-5 on
        the quality suite (docs/design/backoff-and-risk.md). None: a fixed first back-off
        κ₁ = ``backoff``.
    risk_steps : int
        H >= 1: a step may spend 1/H of what is left of the budget. Default 20, so the
        first step near an obstacle keeps κ₁ = 4.4 standard deviations.
    max_backoff : float
        Cap of κ₁ (standard deviations), >= 0. Default 6: a spent budget would make it
        infinite.
    turn_backoff : float or None
        κ of a later step at which the nominal turns in place (moves less than one step's
        position noise σ_p while turning at half ω_max or more), >= 0: a robot that turns
        in place cannot steer away from the noise until it has turned. None (default):
        ``backoff`` there too. ``backoff=2.0, turn_backoff=2.5`` tracks better on the
        quality suite but is not certified: 1 collision in 2,000 runs of random-9
        (docs/design/tracking-quality.md). The CEC's only (an :class:`mpc.NLP`'s
        back-offs are fixed for a run).
    """

    margin: Any = 0.002
    backoff: float = 2.5
    backoff_steps: int | None = 6
    risk: float | None = 1e-4
    risk_steps: int = 20
    max_backoff: float = 6.0
    turn_backoff: float | None = None

    def __post_init__(self) -> None:
        _put(self, "margin", _margin(self.margin))
        if self.turn_backoff is not None:
            turn = check_number("turn_backoff", self.turn_backoff, 0.0, limit=MAGNITUDE_LIMIT)
            _put(self, "turn_backoff", turn)
        _put(self, "backoff", check_number("backoff", self.backoff, 0.0, limit=MAGNITUDE_LIMIT))
        if self.backoff_steps is not None:
            _put(self, "backoff_steps", check_int("backoff_steps", self.backoff_steps, 1))
        if self.risk is not None:
            risk = check_number("risk", self.risk, 0.0, 1.0, low_open=True, high_open=True)
            _put(self, "risk", risk)
        _put(self, "risk_steps", check_int("risk_steps", self.risk_steps, 1))
        _put(
            self,
            "max_backoff",
            check_number("max_backoff", self.max_backoff, 0.0, limit=MAGNITUDE_LIMIT),
        )


@dataclass(frozen=True, eq=False)
class SQPSettings:
    """The sequential QPs of a step, their solver and the step's time budget.

    Attributes
    ----------
    sqp_iters : int
        Most QPs per step, >= 1. Default 2: a second QP only when the first moved the
        plan more than ``sqp_tol`` (a quarter of the course's steps). 1: one QP a step.
    sqp_tol : float
        Re-linearise while the plan moved more than this from its nominal (max norm, m
        and rad), >= 0. Default 0.2.
    iteration_budget : int or None
        Solver iterations per step, shared by its QPs, >= 1 (None: each QP has the
        solver's own cap). Default 250: bounds the step's time (OSQP: about 2 µs an
        iteration).
    linearization_speed : float
        The heading's effect on the predicted positions is linearised at a speed of at
        least this (m/s), >= 0. Default 0.1: a stopped plan still sees that turning, then
        driving, gets it round an obstacle.
    halfspace_guide : bool
        Lead the plan round an obstacle that the reference runs through, on one side
        (:func:`mpc.linearize.guided_normals`): at steps 2 ... N whose reference is inside
        an obstacle's back-off, the tangent half-space is taken beside the reference on
        the nominal's side when that is less in the reference's way than the nominal's.
        The side is the nominal's, unless the back-offs of the disc and a wall close it.
        Default True: with the nominal's half-space alone, a plan stopped in front of
        such an obstacle sees no way round it and waits (circle, lemniscate). Static
        discs only: a scenario with moving obstacles keeps the nominal's half-spaces.
    guide_reach : float
        The guide point's largest lead over the nominal along the obstacle (m), > 0.
        Default 0.25: half a step at 1 m/s, so the guide does not ask for a position the
        robot cannot reach (an unlimited lead sent it the long way round on random-0).
    gap_hull : bool
        Where the back-offs of two obstacles overlap (no way between them), steps 2 ... N
        in front of the pair take the outer common tangent of the two
        (:func:`mpc.linearize.hull_normals`) instead of each one's own. Default True:
        the two tangents meet in a corner in front of the closed gap, where a plan stays
        (random-8). Static discs only, like ``halfspace_guide``: with moving obstacles
        both are left out.
    gap_backoff : bool or None
        In a gap between two obstacles, or an obstacle and a wall, that the first step's
        back-off m_1 leaves open but a later step's m_t closes (2 m_1 <= width < 2 m_t),
        steps 2 ... N whose nominal or reference is within m_t of both sides take the
        back-off max(m_1, width / 2) on both (:func:`mpc.linearize.gap_margins`); the
        first step keeps m_1. The plan can then enter a gap the robot can pass instead of
        waiting at its mouth (random-13, random-22), but it also enters gaps that lead
        into a dead end a short horizon cannot see (random-1; docs/design/gap-backoff.md).
        Default None: chosen per scenario with the horizon
        (:func:`mpc.horizon.choose_horizon`: where the scene has a gap the cap can act
        on, one more noise-free run, at the horizon chosen, with the cap; kept only when
        it tracks clearly better than without, by the horizon's rule; a horizon set has
        its cap chosen too). True or False: as set, and no run. Static discs only, like
        the hull.
    path_field : bool
        Pull a predicted position round the obstacles by the open way
        (:mod:`mpc.field`): where the shortest path to its reference that keeps m_1 is
        longer than the straight line by more than ``path_detour``, the tracking cost
        pulls the position along that path, as far as the reference is, instead of at
        the reference. Default True: a plan no longer waits in front of obstacles whose
        back-offs close the straight way (random-8, random-22; 16 stalled runs of 185 on
        the suite instead of 21, docs/design/path-field.md). Static discs only.
    path_detour : float
        The detour (m, > 0) above which ``path_field`` replaces a reference. Default 0.5:
        going round one disc whose back-off the straight way crosses is the guide's.
    path_resolution : float
        The path field's grid cell (m, > 0). Default 0.1.
    path_corridor : float
        How far beyond m_1 the path field's ways keep from the obstacles and walls, as a
        share of m_2 − m_1 (>= 0): its paths keep m_1 + ``path_corridor`` (m_2 − m_1).
        Default 0.25: a gap that m_1 just leaves open is closed by the later steps'
        back-offs, and a plan the field sends into it waits at its mouth (random-22 with
        ``risk`` 1e-4: 5 of 5 runs stalled at 0, none at 0.25; docs/design/path-field.md).
    moving_screen : float or None
        A moving disc is screened out of a QP (its rows relaxed, its half-spaces not
        computed) while its edge stays farther than this many steps of travel at the
        fastest speed (``moving_screen · max|v| · dt``, m) beyond the back-off from the
        nominal position at every step of the horizon, each where it is at that step;
        >= 0. Default 2.0: a moving disc crosses the box in a run and is that far from
        the plan at most steps, where its rows are free of effect but not of cost; the
        guard's checks still take every disc. None: every disc keeps its rows.
    solver : str or mpc.backends.Backend
        The QP backend: ``"osqp"`` (default, the fast path), ``"cvxpy"`` or any installed
        qpsolvers name (:func:`mpc.available_solvers`), or a backend object (its
        ``reset(qp)`` is called before every run).
    solver_options : dict or None
        Settings of the named backend (:func:`mpc.backends.check_solver_options`: OSQP's
        are checked key by key). Default None: :data:`mpc.OSQP_SETTINGS`.
    accept_inaccurate : bool
        Use a solution the solver calls inaccurate when its first step keeps m_1 − margin.
        Default True: such QPs (9 % on the course) are not rescued.
    rescue_solver : str or None
        The backend that re-solves a QP the main one failed on. Default "auto": DAQP with
        the OSQP fast path when installed; None: no rescue.
    """

    sqp_iters: int = 2
    sqp_tol: float = 0.2
    iteration_budget: int | None = 250
    linearization_speed: float = 0.1
    halfspace_guide: bool = True
    guide_reach: float = 0.25
    gap_hull: bool = True
    gap_backoff: bool | None = None
    path_field: bool = True
    path_detour: float = 0.5
    path_resolution: float = 0.1
    path_corridor: float = 0.25
    moving_screen: float | None = 2.0
    solver: str | Backend = "osqp"
    solver_options: dict[str, Any] | None = field(default=None)
    accept_inaccurate: bool = True
    rescue_solver: str | None = "auto"

    def __post_init__(self) -> None:
        _put(self, "sqp_iters", check_int("sqp_iters", self.sqp_iters, 1))
        _put(self, "sqp_tol", check_number("sqp_tol", self.sqp_tol, 0.0, limit=MAGNITUDE_LIMIT))
        if self.iteration_budget is not None:
            budget = check_int("iteration_budget", self.iteration_budget, 1)
            _put(self, "iteration_budget", budget)
        speed = check_number(
            "linearization_speed", self.linearization_speed, 0.0, limit=MAGNITUDE_LIMIT
        )
        _put(self, "linearization_speed", speed)
        for flag in ("halfspace_guide", "gap_hull", "gap_backoff", "path_field"):
            value = getattr(self, flag)
            if flag == "gap_backoff" and value is None:
                continue
            if not isinstance(value, (bool, np.bool_)):
                choice = " or None" if flag == "gap_backoff" else ""
                raise TypeError(f"{flag} must be True or False{choice}, got {value!r}")
            _put(self, flag, bool(value))
        for name in ("path_detour", "path_resolution"):
            _put(
                self,
                name,
                check_number(name, getattr(self, name), 0.0, low_open=True, limit=MAGNITUDE_LIMIT),
            )
        corridor = check_number("path_corridor", self.path_corridor, 0.0, limit=MAGNITUDE_LIMIT)
        _put(self, "path_corridor", corridor)
        reach = check_number(
            "guide_reach", self.guide_reach, 0.0, low_open=True, limit=MAGNITUDE_LIMIT
        )
        _put(self, "guide_reach", reach)
        if self.moving_screen is not None:
            _put(
                self,
                "moving_screen",
                check_number("moving_screen", self.moving_screen, 0.0, limit=MAGNITUDE_LIMIT),
            )
        if not isinstance(self.solver, (str, Backend)):
            raise TypeError(
                f"solver must be a backend name (str) or an mpc.backends.Backend, "
                f"got {self.solver!r}"
            )
        if isinstance(self.solver, str):
            if self.solver not in available_solvers():
                raise SolverNotFound(self.solver, available_solvers())
            options = check_solver_options(self.solver, self.solver_options)
            _put(self, "solver_options", options)
        elif self.solver_options is not None:
            raise ValueError(
                f"solver_options are for a backend given by name; a backend object "
                f"({self.solver!r}) is configured when it is built, got {self.solver_options!r}"
            )
        if not isinstance(self.accept_inaccurate, (bool, np.bool_)):
            raise TypeError(
                f"accept_inaccurate must be True or False, got {self.accept_inaccurate!r}"
            )
        _put(self, "accept_inaccurate", bool(self.accept_inaccurate))
        if self.rescue_solver is not None and not isinstance(self.rescue_solver, str):
            raise TypeError(
                f"rescue_solver must be a backend name, 'auto' or None, got {self.rescue_solver!r}"
            )
        if self.rescue_solver not in (None, "auto") and self.rescue_solver not in (
            available_solvers()
        ):
            raise SolverNotFound(self.rescue_solver, available_solvers(), "rescue_solver")


@dataclass(frozen=True, eq=False)
class SlackSettings:
    """The penalties of the soft obstacle and box rows (one slack s_t per step).

    Attributes
    ----------
    slack_penalty : float
        ρ, the exact L1 penalty per metre of slack, > 0. Default 20: above the rows'
        multipliers on the course (99th percentile about 7).
    slack_quadratic : float
        μ, an extra ½ μ s², >= 0. Default 1000: keeps the duals, and OSQP's iterations,
        moderate when the noise forces a violation.
    first_step_penalty : float
        Multiplier of ρ and μ on the first step, > 0. Default 10: the executed step's
        back-off is not traded for tracking later.
    """

    slack_penalty: float = 20.0
    slack_quadratic: float = 1000.0
    first_step_penalty: float = 10.0

    def __post_init__(self) -> None:
        rho = check_number(
            "slack_penalty", self.slack_penalty, 0.0, low_open=True, limit=MAGNITUDE_LIMIT
        )
        _put(self, "slack_penalty", rho)
        _put(
            self,
            "slack_quadratic",
            check_number("slack_quadratic", self.slack_quadratic, 0.0, limit=MAGNITUDE_LIMIT),
        )
        first = check_number(
            "first_step_penalty", self.first_step_penalty, 0.0, low_open=True, limit=MAGNITUDE_LIMIT
        )
        _put(self, "first_step_penalty", first)


@dataclass(frozen=True, eq=False)
class EscapeSettings:
    """The escape check inside the first back-off (:mod:`sim.safety.escape`).

    Attributes
    ----------
    escape_steps : int or None
        H >= 1, steps rolled out by the check (None: no check). Default 4: the plan that
        turns in place beside an obstacle, while the noise pushes it in, drives off.
    escape_backoff : float
        κ_e >= 0, standard deviations of the check's margin κ_e σ_p √t. Default 3.
    """

    escape_steps: int | None = escape.DEFAULT_STEPS
    escape_backoff: float = escape.DEFAULT_BACKOFF

    def __post_init__(self) -> None:
        if self.escape_steps is not None:
            _put(self, "escape_steps", check_int("escape_steps", self.escape_steps, 1))
        _put(
            self,
            "escape_backoff",
            check_number("escape_backoff", self.escape_backoff, 0.0, limit=MAGNITUDE_LIMIT),
        )


class Grouped:
    """Base of settings made of groups, which also take and show every field flat.

    A subclass is a frozen dataclass (``init=False``) whose fields are the groups (and
    its own plain fields); :attr:`GROUPS` maps each group's name to its class and
    :attr:`DEFAULTS` to the keywords of the subclass's default group. Its ``__init__``
    takes the groups and the flat fields by keyword (a flat field overrides its group's);
    each flat field is a read-only property.
    """

    GROUPS: ClassVar[dict[str, type]] = {}
    DEFAULTS: ClassVar[dict[str, dict[str, Any]]] = {}
    #: flat field name -> the name of its group (set for each subclass)
    FLAT: ClassVar[dict[str, str]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.FLAT = {f.name: g for g, klass in cls.GROUPS.items() for f in fields(klass)}
        for name, group in cls.FLAT.items():
            setattr(cls, name, property(lambda self, g=group, n=name: getattr(getattr(self, g), n)))

    def __init__(self, **values: Any) -> None:
        cls = type(self)
        own = [f.name for f in fields(cls) if f.name not in cls.GROUPS]
        unknown = sorted(set(values) - set(cls.FLAT) - set(cls.GROUPS) - set(own))
        if unknown:
            raise TypeError(f"unknown {cls.__name__} fields {unknown}; known: {cls.names()}")
        for group, klass in cls.GROUPS.items():
            base = values.get(group)
            flat = {n: values[n] for n, g in cls.FLAT.items() if g == group and n in values}
            if base is None:
                value = klass(**{**cls.DEFAULTS.get(group, {}), **flat})
            elif not isinstance(base, klass):
                raise TypeError(f"{group} must be an mpc.{klass.__name__}, got {base!r}")
            else:
                value = _replace(base, flat) if flat else base
            _put(self, group, value)
        for f in fields(cls):
            if f.name in own:
                _put(self, f.name, values.get(f.name, f.default))
        self.__post_init__()

    def __post_init__(self) -> None:
        """Checks of the subclass's own fields and of how the groups fit together."""

    @classmethod
    def names(cls) -> list[str]:
        """Every flat field name, and the own fields, sorted."""
        own = [f.name for f in fields(cls) if f.name not in cls.GROUPS]
        return sorted([*cls.FLAT, *own])

    def as_dict(self) -> dict[str, Any]:
        """Every field flat, ``{name: value}``, in group order (the groups' own values)."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in self.GROUPS:
                out.update({g.name: getattr(value, g.name) for g in fields(value)})
            else:
                out[f.name] = value
        return out

    def replace(self, **changes: Any):
        """A validated copy with ``changes`` (flat fields or whole groups).

        Unknown names are a TypeError naming them.
        """
        cls = type(self)
        unknown = sorted(set(changes) - set(cls.FLAT) - {f.name for f in fields(self)})
        if unknown:
            raise TypeError(
                f"unknown {cls.__name__.replace('Settings', '')} settings {unknown}; "
                f"known: {cls.names()}"
            )
        if not changes:
            return self
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return cls(**values)


def _replace(group: Any, changes: dict[str, Any]) -> Any:
    values = {f.name: getattr(group, f.name) for f in fields(group)}
    values.update(changes)
    return type(group)(**values)


@dataclass(frozen=True, eq=False, init=False)
class CECSettings(Grouped):
    """Everything :class:`mpc.CEC` is configured by, except the scenario; validated once.

    Five groups: ``cost`` (:class:`CostSettings`), ``safety`` (:class:`SafetySettings`),
    ``sqp`` (:class:`SQPSettings`), ``slacks`` (:class:`SlackSettings`) and ``escape``
    (:class:`EscapeSettings`), whose docstrings give each field's meaning, unit, default
    and reason. Every field is also a flat keyword and attribute:
    ``CECSettings(horizon=12)``, ``CECSettings(cost=CostSettings(horizon=12))`` and
    ``CECSettings().replace(horizon=12)`` are the same settings, and ``s.horizon`` is
    ``s.cost.horizon``; ``mpc.CEC(scenario, settings=s, horizon=12)`` overrides ``s``.

    Raises
    ------
    ValueError
        Naming the field and the value, for any invalid one (``margin`` must be one
        number for the CEC); :class:`mpc.SolverNotFound` for a solver or rescue solver
        that is not installed, listing those that are.
    TypeError
        For an unknown field, a group of the wrong class, or a value of the wrong type
        where the field says so (``solver``, ``solver_options``, ``accept_inaccurate``,
        ``rescue_solver``).
    """

    GROUPS: ClassVar[dict[str, type]] = {
        "cost": CostSettings,
        "safety": SafetySettings,
        "sqp": SQPSettings,
        "slacks": SlackSettings,
        "escape": EscapeSettings,
    }

    cost: CostSettings
    safety: SafetySettings
    sqp: SQPSettings
    slacks: SlackSettings
    escape: EscapeSettings

    def __post_init__(self) -> None:
        if np.ndim(self.safety.margin) != 0:
            raise ValueError(
                f"margin must be one number >= 0 for the CEC, got "
                f"{np.asarray(self.safety.margin).tolist()}"
            )
