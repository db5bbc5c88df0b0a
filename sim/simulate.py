"""Closed-loop runs of a controller on a scenario, and the metrics they are judged by.

A controller is any callable ``controller(k: int, x: ndarray) -> ndarray`` of shape (2,),
optionally with a ``reset()`` method that :func:`simulate` calls before the run and a
``step_info()`` method returning diagnostics of its most recent call (a dict of bool, int,
float or str, the same keys at every call), which :func:`simulate` collects into
:attr:`Result.info`.

A controller built for a scenario exposes it as a public ``scenario`` attribute (``mpc.CEC``,
``mpc.NLP``, ``gpi.Policy``, :class:`sim.PController`), and a receding-horizon controller its
``horizon`` (the number of reference steps past ``k`` it reads at step ``k``):
:func:`simulate` then refuses to run it on a scenario that poses another problem
(:func:`check_controller_scenario`) and validates the reference at every step it reads
(:func:`check_reference_horizon`).
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.model import step, wrap_angle
from sim.scenario import (
    MAX_STEP_INDEX,
    MAX_STEPS,
    REFERENCE_HORIZON_ALLOWANCE,
    Scenario,
    reference_table,
)
from sim.validation import (
    WrongTypeError,
    check_bool,
    check_instance,
    check_int,
    check_seed,
    float_array,
)

__all__ = [
    "MAX_STEP_INDEX",
    "Controller",
    "Result",
    "check_controller_scenario",
    "check_reference_horizon",
    "check_state",
    "check_step",
    "info_summary",
    "simulate",
]


@runtime_checkable
class Controller(Protocol):
    """The controller protocol: ``u = controller(k, x)`` with ``u`` of shape (2,)."""

    def __call__(self, k: int, x: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True, eq=False)
class Result:
    """One closed-loop run.

    Attributes
    ----------
    scenario : Scenario
        The scenario that was run.
    states : ndarray, shape (N + 1, 3)
        x_0 ... x_N.
    controls : ndarray, shape (N, 2)
        The controls applied (after clipping), u_0 ... u_{N-1}.
    refs : ndarray, shape (N + 1, 3)
        The reference at steps 0 ... N.
    step_times : ndarray, shape (N,)
        Seconds spent inside the controller at each step.
    clipped : int
        Steps at which the controller returned a control outside the limits.
    seed : int or None
        The noise seed.
    info : dict of str to ndarray, shape (N,)
        The controller's per-step diagnostics (its ``step_info()`` after each call), one
        array per key; empty when the controller has no ``step_info``.
    """

    scenario: Scenario
    states: NDArray[np.float64]
    controls: NDArray[np.float64]
    refs: NDArray[np.float64]
    step_times: NDArray[np.float64]
    clipped: int
    seed: int | None = None
    info: dict[str, NDArray] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        """Number of control steps N."""
        return len(self.controls)

    @property
    def position_errors(self) -> NDArray[np.float64]:
        """‖p_k − r_k‖ for k = 0 ... N (state and reference at the same time)."""
        return np.linalg.norm(self.states[:, :2] - self.refs[:, :2], axis=1)

    @property
    def heading_errors(self) -> NDArray[np.float64]:
        """|wrap(θ_k − α_k)| for k = 0 ... N."""
        return np.abs(wrap_angle(self.states[:, 2] - self.refs[:, 2]))

    @property
    def error_trans(self) -> float:
        """Σ_{k=1..N} ‖p_k − r_k‖ (the problem statement's aligned error)."""
        return float(self.position_errors[1:].sum())

    @property
    def error_rot(self) -> float:
        """Σ_{k=1..N} |wrap(θ_k − α_k)|."""
        return float(self.heading_errors[1:].sum())

    @property
    def course_error_trans(self) -> float:
        """Σ_{k=0..N-1} ‖p_{k+1} − r_k‖, the course starter code's convention."""
        return float(np.linalg.norm(self.states[1:, :2] - self.refs[:-1, :2], axis=1).sum())

    @property
    def course_error_rot(self) -> float:
        """Σ_{k=0..N-1} |wrap(θ_{k+1} − α_k)|, the course starter code's convention."""
        return float(np.abs(wrap_angle(self.states[1:, 2] - self.refs[:-1, 2])).sum())

    @property
    def clearances(self) -> NDArray[np.float64]:
        """Signed distance of x_0 ... x_N to the edge of the free space (each state against
        the obstacles where they are at its step: moving obstacles move)."""
        return self._along_run(self.scenario.clearance)

    @property
    def collisions(self) -> int:
        """Number of steps k = 1 ... N at which the robot is outside the free space (the
        moving obstacles where they are at step k)."""
        return int(np.count_nonzero(self.collision_mask[1:]))

    @property
    def collision_mask(self) -> NDArray[np.bool_]:
        """Whether x_k is outside the free space at step k, for k = 0 ... N."""
        return self._along_run(self.scenario.in_collision)

    def _along_run(self, query: Callable[..., NDArray]) -> NDArray:
        """``query`` (a :class:`Scenario` method taking positions and steps ``k``) at the
        positions of x_0 ... x_N, each at its own step when obstacles move."""
        positions = self.states[:, :2]
        if not self.scenario.moving_obstacles:
            return query(positions)
        return query(positions, k=np.arange(len(self.states)))

    @property
    def min_clearance(self) -> float:
        """Smallest signed distance to an obstacle or the box over the run (< 0: a hit):
        over the steps k = 1 ... N the controller drove to (x_0 is given, not driven)."""
        return float(self.clearances[1:].min())

    @property
    def min_clearance_step(self) -> int:
        """The step k in 1 ... N of :attr:`min_clearance` (the first one on a tie): where
        the run came closest, by the same definition."""
        return int(np.argmin(self.clearances[1:])) + 1

    @property
    def stalled(self) -> NDArray[np.bool_]:
        """Whether each step k = 0 ... N is stalled (:func:`sim.stall.stalled_mask`).

        Step k is stalled if, over the last 20 steps, the reference advanced at least
        1 m along its path and the robot's progress along it was less than a quarter of
        that; the robot's progress is the farthest arc length of the reference point it
        is at, followed step by step (see :mod:`sim.stall` for the exact definition).
        """
        from sim.stall import stalled_mask

        return stalled_mask(
            self.states,
            self.refs,
            max(abs(v) for v in self.scenario.v_range),
            self.scenario.dt,
        )

    @property
    def stalled_steps(self) -> int:
        """Number of stalled steps k = 1 ... N (see :attr:`stalled`); 0 on a run that tracks."""
        return int(np.count_nonzero(self.stalled[1:]))

    @property
    def total_time(self) -> float:
        """Seconds spent in the controller over the run."""
        return float(self.step_times.sum())

    def info_summary(self) -> dict[str, Any]:
        """:attr:`info` aggregated over the steps (see :func:`sim.simulate.info_summary`):
        the share of steps for bool keys, the mean for numbers, the share of each value
        for str keys."""
        return info_summary(self.info)

    def summary(self) -> dict:
        """The metrics and timings as a JSON-serialisable dict."""
        ms = self.step_times * 1e3
        return {
            "scenario": self.scenario.name,
            "seed": self.seed,
            "steps": self.steps,
            "error_trans": self.error_trans,
            "error_rot": self.error_rot,
            "course_error_trans": self.course_error_trans,
            "course_error_rot": self.course_error_rot,
            "collisions": self.collisions,
            "min_clearance": self.min_clearance,
            "clipped": int(self.clipped),
            "stalled_steps": self.stalled_steps,
            "total_time_s": self.total_time,
            "mean_ms": float(ms.mean()),
            "median_ms": float(np.median(ms)),
            "p95_ms": float(np.percentile(ms, 95)),
            "p99_ms": float(np.percentile(ms, 99)),
            "max_ms": float(ms.max()),
        }


def _check_control(k: int, u) -> NDArray[np.float64]:
    arr = float_array(u)
    if arr is None:
        raise WrongTypeError(f"controller returned a non-numeric control at step {k}: {u!r}")
    if arr.shape != (2,):
        raise ValueError(
            f"controller must return shape (2,), got shape {arr.shape} at step {k}: {u!r}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"controller returned a non-finite control at step {k}: {arr.tolist()}")
    return arr


def _info_kind(value: Any) -> str | None:
    if isinstance(value, (bool, np.bool_)):
        return "bool"
    if isinstance(value, (str, np.str_)):
        return "str"
    if isinstance(value, (int, np.integer)):
        return "int"
    if isinstance(value, (float, np.floating)):
        return "float"
    return None


class _InfoRecorder:
    """Collects ``controller.step_info()`` after each call into one list per key."""

    def __init__(self, step_info):
        self.step_info = step_info
        self.columns: dict[str, list] = {}
        self.kinds: dict[str, str] = {}

    def record(self, k: int) -> None:
        info = self.step_info()
        if not isinstance(info, Mapping):
            raise TypeError(f"controller.step_info() must return a dict, got {info!r} at step {k}")
        if k == 0:
            self.columns = {key: [] for key in info}
        elif info.keys() != self.columns.keys():
            raise ValueError(
                f"controller.step_info() must return the same keys at every step, got "
                f"{sorted(map(str, info))} at step {k} and {sorted(self.columns)} at step 0"
            )
        for key, value in info.items():
            kind = _info_kind(value)
            if not isinstance(key, str) or kind is None:
                raise TypeError(
                    f"controller.step_info() must map str keys to bool, int, float or str, "
                    f"got {key!r}: {value!r} at step {k}"
                )
            known = self.kinds.setdefault(key, kind)
            if known != kind and {known, kind} != {"int", "float"}:
                raise TypeError(
                    f"controller.step_info()[{key!r}] must keep one type, got {kind} "
                    f"{value!r} at step {k} after {known}"
                )
            self.columns[key].append(value)

    def arrays(self) -> dict[str, NDArray]:
        return {key: np.asarray(values) for key, values in self.columns.items()}


def info_summary(info: Mapping[str, ArrayLike]) -> dict[str, Any]:
    """Per-step controller diagnostics (see :attr:`sim.Result.info`) aggregated over steps.

    Returns
    -------
    dict
        Per key: the share of steps at which it is true for bools (e.g. ``rescued``: the
        share of rescued QPs), the mean for numbers, and ``{value: share of steps}`` for
        strings (e.g. ``fallback``: ``{"": 0.98, "shift": 0.02}``).
    """
    out: dict[str, Any] = {}
    for key, values in info.items():
        arr = np.asarray(values)
        if arr.size == 0:
            continue
        if arr.dtype.kind == "b":
            out[key] = float(arr.mean())
        elif arr.dtype.kind in "iuf":
            out[key] = float(arr.astype(float).mean())
        else:
            labels, counts = np.unique(arr.astype(str), return_counts=True)
            out[key] = {str(v): float(c / arr.size) for v, c in zip(labels, counts)}
    return out


def check_step(k: Any) -> int:
    """The step index ``k`` a controller is called with, as an int >= 0.

    Python and numpy integers are accepted; bools, floats (``1.7`` is not silently
    truncated to step 1), strings and arrays are refused.

    Raises
    ------
    TypeError
        If ``k`` is not an int (a bool is refused).
    ValueError
        If ``k`` < 0 or ``k`` > :data:`MAX_STEP_INDEX`.
    """
    if isinstance(k, (bool, np.bool_)) or not isinstance(k, (int, np.integer)):
        raise TypeError(f"k must be an int (the step index), got {type(k).__name__} {k!r}")
    if k < 0:
        raise ValueError(f"k must be an int >= 0 (the step index), got {k!r}")
    if k > MAX_STEP_INDEX:
        raise ValueError(
            f"k must be <= 2**62 (the step index; sim.simulate.MAX_STEP_INDEX), got {k!r}"
        )
    return int(k)


def check_state(x: Any) -> NDArray[np.float64]:
    """The state ``x`` a controller is called with, as a (3,) float array (px, py, theta).

    Raises
    ------
    TypeError
        If ``x`` is not numbers (a string, None, bools, objects).
    ValueError
        If it is not 3 finite numbers.
    """
    arr = float_array(x)
    if arr is None:
        raise WrongTypeError(f"x must be 3 finite numbers (px, py, theta), got {x!r}")
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"x must be 3 finite numbers (px, py, theta), got {arr.tolist()!r}")
    return arr


def _horizon_of(controller: Any) -> int:
    """The number of reference steps past ``k`` the controller declares it reads (0 if none)."""
    horizon = getattr(controller, "horizon", None)
    if (
        isinstance(horizon, (bool, np.bool_))
        or not isinstance(horizon, (int, np.integer))
        or horizon < 0
    ):
        return 0
    return int(horizon)


def _reference_table(scenario: Scenario, n: int, context: str) -> NDArray[np.float64]:
    """``scenario.references(0 ... n - 1)``, checked finite; errors end with ``context``."""
    return reference_table(scenario.references, n, f"in scenario {scenario.name!r}; {context}")


def check_reference_horizon(
    scenario: Scenario, horizon: int, steps: int | None = None
) -> NDArray[np.float64]:
    """Validate the reference at every step a receding-horizon controller reads in a run.

    A controller with a horizon of ``H`` steps called at k = 0 ... ``steps`` − 1 reads
    r_{k+1} ... r_{k+H}, and the run's metrics read r_0 ... r_steps: the steps
    k = 0 ... ``steps`` + max(H, 1) − 1. :class:`sim.Scenario` validates a non-periodic
    reference over ``steps`` + 1 + :data:`sim.scenario.REFERENCE_HORIZON_ALLOWANCE` steps
    when it is built, so a horizon of more than that allowance + 1 (65) steps reads steps
    nobody validated; this function validates them. A periodic reference is validated over
    one period when the scenario is built and needs nothing more.

    Parameters
    ----------
    scenario : Scenario
    horizon : int
        Reference steps read past ``k``, in [0, :data:`sim.scenario.MAX_STEPS`].
    steps : int, optional
        The run's length, in [1, :data:`sim.scenario.MAX_STEPS`]; ``scenario.steps`` by
        default.

    Returns
    -------
    ndarray, shape (n, 3)
        The reference at k = 0 ... n − 1: one period for a periodic reference, else
        n = ``steps`` + max(``horizon``, 1).

    Raises
    ------
    TypeError
        If ``scenario`` is not a :class:`sim.Scenario`.
    ValueError
        If ``horizon`` or ``steps`` is not an int in its range, or if the reference fails
        or is not finite at a step read (naming the step, the value and the horizon).
    """
    check_instance("scenario", scenario, Scenario, "a sim.Scenario")
    horizon = check_int("horizon", horizon, 0, MAX_STEPS)
    steps = scenario.steps if steps is None else check_int("steps", steps, 1, MAX_STEPS)
    if scenario.period is not None:
        return scenario.references(np.arange(scenario.period))
    n = steps + max(horizon, 1)
    context = (
        f"a controller with a horizon of {horizon} steps on a run of {steps} steps reads "
        f"the reference at k = 0..{n - 1}: shorten the horizon or the run, or give a "
        "reference that is finite there"
    )
    return _reference_table(scenario, n, context)


#: Decimals the reference is rounded to before it is compared or hashed (as in
#: :meth:`sim.Scenario.fingerprint` and :func:`gpi.mdp_fingerprint`).
_REFERENCE_DECIMALS = 12


def _problem_parts(
    scenario: Scenario, table: NDArray[np.float64], moving_steps: int
) -> dict[str, NDArray]:
    """What a controller built for ``scenario`` depends on, by name (see
    :func:`check_controller_scenario`)."""
    period = -1.0 if scenario.period is None else float(scenario.period)
    parts = {
        "reference": np.concatenate([[period], np.round(table, _REFERENCE_DECIMALS).ravel()]),
        "obstacles": scenario.obstacles,
        "bounds": np.array(scenario.bounds),
        "dt": np.array([scenario.dt]),
        "noise_std": np.array(scenario.noise_std),
        "limits (v_range and w_range)": np.array([*scenario.v_range, *scenario.w_range]),
    }
    if scenario.moving_obstacles:  # (only then: a static problem's digest is unchanged)
        k = np.arange(moving_steps)
        parts["moving obstacles"] = np.round(scenario.obstacles_at(k), _REFERENCE_DECIMALS)
    return {
        name: np.ascontiguousarray(part, dtype=np.float64) + 0.0 for name, part in parts.items()
    }


def _problem_digest(parts: dict[str, NDArray]) -> str:
    digest = hashlib.sha256(b"sim.controller-problem/1")
    for name, part in parts.items():
        digest.update(f"{name}{part.shape}".encode())
        digest.update(part.tobytes())
    return digest.hexdigest()[:12]


def check_controller_scenario(controller: Any, scenario: Scenario) -> None:
    """Refuse to run a controller built for one scenario on a scenario posing another problem.

    A controller that knows its scenario exposes it as a public ``scenario`` attribute
    (``mpc.CEC``, ``mpc.NLP``, ``gpi.Policy``, :class:`sim.PController`); a controller
    without one (a plain function) is not checked. The two scenarios must pose the same
    problem: the same reference — its period and its values at every step the run
    measures and the controller reads (one period for a periodic reference; else
    k = 0 ... ``scenario.steps`` + max(H, 1) − 1, H the controller's ``horizon``
    attribute, 0 without one) — the same moving obstacles (their discs at every step
    the run reads) and the same obstacles, bounds, ``dt``, ``noise_std``
    (the controllers' safety back-offs depend on it), ``v_range`` and ``w_range``. What
    a feedback controller does not depend on may differ: the start ``x0``, the run length
    ``steps`` (``course().replace(steps=100)`` runs a controller built for the 240-step
    course; a controller with a ``last_step`` attribute, the last step it is defined at,
    e.g. a GPI policy of a finite horizon, refuses more steps than that) and the
    ``name``. The controller's own reference is also validated at every
    step its horizon reads (:func:`check_reference_horizon`).

    Called by :func:`simulate` before the first step, and so by every run of
    :func:`sim.evaluate` and :func:`sim.certify`.

    Parameters
    ----------
    controller : object
        The controller.
    scenario : Scenario
        The scenario it is to run on.

    Raises
    ------
    TypeError
        If ``scenario`` is not a :class:`sim.Scenario`.
    ValueError
        If the problems differ: the message names both scenarios, a fingerprint of each
        problem (12 hex digits), what differs and how to fix it; or if a reference is not
        finite at a step the controller reads.
    """
    check_instance("scenario", scenario, Scenario, "a sim.Scenario")
    own = getattr(controller, "scenario", None)
    if not isinstance(own, Scenario):
        return
    horizon = _horizon_of(controller)
    if own is scenario:
        if scenario.period is None and horizon > 1 + REFERENCE_HORIZON_ALLOWANCE:
            check_reference_horizon(scenario, horizon)
        return
    if own.period is not None and own.period == scenario.period:
        k = np.arange(own.period)  # both validated over one period when they were built
        mine, theirs = own.references(k), scenario.references(k)
    else:
        n = scenario.steps + max(horizon, 1)
        context = (
            f"a controller with a horizon of {horizon} steps on a run of {scenario.steps} "
            f"steps reads the reference at k = 0..{n - 1}"
        )
        mine = _reference_table(own, n, context + " (the controller's scenario)")
        theirs = _reference_table(scenario, n, context + " (the run's scenario)")
    n_moving = scenario.steps + max(horizon, 1)  # the steps of the run's discs read
    ours = _problem_parts(own, mine, n_moving)
    others = _problem_parts(scenario, theirs, n_moving)
    differ = [
        name
        for name in {**ours, **others}
        if name not in ours
        or name not in others
        or ours[name].shape != others[name].shape
        or not np.array_equal(ours[name], others[name])
    ]
    if not differ:
        _check_last_step(controller, own, scenario)
        return
    raise ValueError(
        f"controller was built for scenario {own.name!r} (problem fingerprint "
        f"{_problem_digest(ours)}) but is run on scenario {scenario.name!r} "
        f"({_problem_digest(others)}): their {', '.join(differ)} differ. Build the "
        "controller for the scenario it runs on (e.g. mpc.CEC(scenario), "
        "gpi.solve_cached(scenario), sim.PController(scenario)) or run it on "
        "controller.scenario; only x0, steps and name may differ"
    )


def _check_last_step(controller: Any, own: Scenario, scenario: Scenario) -> None:
    """Refuse a run longer than the ``last_step`` the controller declares (if any)."""
    last = getattr(controller, "last_step", None)
    if isinstance(last, (int, np.integer)) and scenario.steps - 1 > last:
        raise ValueError(
            f"controller is defined up to step k = {last} (built for a run of {own.steps} "
            f"steps of scenario {own.name!r}), but the run of scenario {scenario.name!r} has "
            f"{scenario.steps} steps (k = 0..{scenario.steps - 1}): build the controller "
            "for the run's steps (e.g. gpi.solve_cached(scenario), mpc.CEC(scenario))"
        )


def _checked_run(controller: Any, scenario: Any, seed: Any, noise: Any) -> tuple[int | None, bool]:
    """:func:`simulate`'s arguments checked: (seed, noise)."""
    check_instance("scenario", scenario, Scenario, "a sim.Scenario")
    if not callable(controller):
        raise TypeError(f"controller must be callable, got {controller!r}")
    return check_seed("seed", seed), check_bool("noise", noise)


def _noise_draws(scenario: Scenario, seed: int | None, noise: bool) -> NDArray[np.float64]:
    """The (steps, 3) motion noise of a run: ``default_rng(seed)`` normals scaled by the
    standard deviations, or zeros without noise."""
    n = scenario.steps
    if not noise:
        return np.zeros((n, 3))
    return np.random.default_rng(seed).standard_normal((n, 3)) * np.asarray(scenario.noise_std)


def simulate(
    controller: Controller,
    scenario: Scenario,
    seed: int | None = None,
    noise: bool = True,
) -> Result:
    """Run ``controller`` in closed loop on ``scenario``.

    The noise of the whole run is drawn up front from ``np.random.default_rng(seed)``, so
    the same seed gives the same noise whatever the controller does.

    Parameters
    ----------
    controller : callable
        ``controller(k, x) -> (2,)``; its ``reset()``, if any, is called first, its
        ``step_info()``, if any, after every call (into :attr:`Result.info`).
    scenario : Scenario
        What to run.
    seed : int, optional
        Seed of the noise generator, >= 0.
    noise : bool
        If False, the noise-free model is run (the generator is not used).

    Returns
    -------
    Result

    Raises
    ------
    TypeError
        For a wrong type of argument, or a ``step_info()`` that is not a dict of
        bool/int/float/str.
    ValueError
        If ``seed`` < 0; if the controller returns a control that is not 2 finite numbers
        (naming the step and the value; finite controls outside the limits are clipped
        and counted); if ``step_info()`` changes its keys; if the reference is not finite
        at a step of the run or of the controller's horizon, or the controller was built
        for another problem (:func:`check_controller_scenario`).
    """
    seed, noise = _checked_run(controller, scenario, seed, noise)
    n = scenario.steps
    refs = reference_table(scenario.references, n + 1, f"in scenario {scenario.name!r}")
    check_controller_scenario(controller, scenario)
    noise_draws = _noise_draws(scenario, seed, noise)
    reset = getattr(controller, "reset", None)
    if callable(reset):
        reset()
    step_info = getattr(controller, "step_info", None)
    recorder = _InfoRecorder(step_info) if callable(step_info) else None

    states = np.empty((n + 1, 3))
    controls = np.empty((n, 2))
    step_times = np.empty(n)
    states[0] = scenario.x0
    states[0, 2] = wrap_angle(states[0, 2])
    lo, hi = np.array([scenario.v_range, scenario.w_range]).T
    clipped = 0
    clock = time.perf_counter
    for k in range(n):
        x = states[k].copy()
        t0 = clock()
        u = controller(k, x)
        step_times[k] = clock() - t0
        if recorder is not None:
            recorder.record(k)
        u = _check_control(k, u)
        u_clipped = np.clip(u, lo, hi)
        clipped += bool(np.any(u_clipped != u))
        controls[k] = u_clipped
        states[k + 1] = step(states[k], u_clipped, scenario.dt, noise_draws[k])
    return Result(
        scenario=scenario,
        states=states,
        controls=controls,
        refs=refs,
        step_times=step_times,
        clipped=clipped,
        seed=seed,
        info={} if recorder is None else recorder.arrays(),
    )
