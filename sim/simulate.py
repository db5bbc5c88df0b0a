"""Closed-loop runs of a controller on a scenario, and the metrics they are judged by.

A controller is any callable ``controller(k: int, x: ndarray) -> ndarray`` of shape (2,),
optionally with a ``reset()`` method that :func:`simulate` calls before the run and a
``step_info()`` method returning diagnostics of its most recent call (a dict of bool, int,
float or str, the same keys at every call), which :func:`simulate` collects into
:attr:`Result.info`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from sim.model import step, wrap_angle
from sim.scenario import Scenario, check_reference_values
from sim.statistics import info_summary
from sim.validation import check_bool, check_seed

__all__ = ["Controller", "Result", "simulate"]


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
        """Signed distance of x_0 ... x_N to the edge of the free space."""
        return self.scenario.clearance(self.states[:, :2])

    @property
    def collisions(self) -> int:
        """Number of steps k = 1 ... N at which the robot is outside the free space."""
        return int(np.count_nonzero(self.scenario.in_collision(self.states[1:, :2])))

    @property
    def min_clearance(self) -> float:
        """Smallest signed distance to an obstacle or the box over the run (< 0: a hit)."""
        return float(self.clearances[1:].min())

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
        """:attr:`info` aggregated over the steps (see :func:`sim.statistics.info_summary`):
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
    try:
        raw = np.asarray(u)
        if raw.dtype.kind not in "iuf":
            raise TypeError
        arr = raw.astype(float)
    except (TypeError, ValueError):
        raise ValueError(f"controller returned a non-numeric control at step {k}: {u!r}") from None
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
        ``controller(k, x) -> (2,)``; its ``reset()`` is called first if it has one, and
        its ``step_info()`` after every call if it has one (collected in
        :attr:`Result.info`).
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
        If ``scenario`` is not a :class:`Scenario`, ``controller`` is not callable,
        ``seed`` is not None or an int, ``noise`` is not a bool, or ``step_info()`` returns
        something other than a dict of bool/int/float/str.
    ValueError
        If ``seed`` < 0; if the controller returns a control that is not 2 finite numbers
        (the message names the step and the value; finite controls outside the limits are
        clipped and counted); if ``step_info()`` changes its keys; or if the reference is
        not finite at a step of the run (naming ``reference``, the step and the value).
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a sim.Scenario, got {type(scenario).__name__}")
    if not callable(controller):
        raise TypeError(f"controller must be callable, got {controller!r}")
    seed = check_seed("seed", seed)
    noise = check_bool("noise", noise)
    n = scenario.steps
    k_all = np.arange(n + 1)
    refs = check_reference_values(scenario.references(k_all), k_all)
    if noise:
        noise_draws = np.random.default_rng(seed).standard_normal((n, 3)) * np.asarray(
            scenario.noise_std
        )
    else:
        noise_draws = np.zeros((n, 3))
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
    lo = np.array([scenario.v_range[0], scenario.w_range[0]])
    hi = np.array([scenario.v_range[1], scenario.w_range[1]])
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
