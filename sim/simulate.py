"""Closed-loop runs of a controller on a scenario, and the metrics they are judged by.

A controller is any callable ``controller(k: int, x: ndarray) -> ndarray`` of shape (2,),
optionally with a ``reset()`` method that :func:`simulate` calls before the run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from sim.model import step, wrap_angle
from sim.scenario import Scenario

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
    """

    scenario: Scenario
    states: NDArray[np.float64]
    controls: NDArray[np.float64]
    refs: NDArray[np.float64]
    step_times: NDArray[np.float64]
    clipped: int
    seed: int | None = None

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
    def total_time(self) -> float:
        """Seconds spent in the controller over the run."""
        return float(self.step_times.sum())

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
            "total_time_s": self.total_time,
            "mean_ms": float(ms.mean()),
            "median_ms": float(np.median(ms)),
            "p95_ms": float(np.percentile(ms, 95)),
            "p99_ms": float(np.percentile(ms, 99)),
            "max_ms": float(ms.max()),
        }


def _check_control(k: int, u) -> NDArray[np.float64]:
    try:
        arr = np.asarray(u, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"controller returned a non-numeric control at step {k}: {u!r}") from None
    if arr.shape != (2,):
        raise ValueError(
            f"controller must return shape (2,), got shape {arr.shape} at step {k}: {u!r}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"controller returned a non-finite control at step {k}: {arr.tolist()}")
    return arr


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
        ``controller(k, x) -> (2,)``; its ``reset()`` is called first if it has one.
    scenario : Scenario
        What to run.
    seed : int, optional
        Seed of the noise generator.
    noise : bool
        If False, the noise-free model is run (the generator is not used).

    Returns
    -------
    Result

    Raises
    ------
    ValueError
        If the controller returns a control that is not 2 finite numbers; the message names
        the step and the value. Finite controls outside the limits are clipped and counted.
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a sim.Scenario, got {type(scenario).__name__}")
    if not callable(controller):
        raise TypeError(f"controller must be callable, got {controller!r}")
    n = scenario.steps
    if noise:
        w = np.random.default_rng(seed).standard_normal((n, 3)) * np.asarray(scenario.noise_std)
    else:
        w = np.zeros((n, 3))
    reset = getattr(controller, "reset", None)
    if callable(reset):
        reset()

    states = np.empty((n + 1, 3))
    controls = np.empty((n, 2))
    step_times = np.empty(n)
    states[0] = scenario.x0
    states[0, 2] = wrap_angle(states[0, 2])
    clipped = 0
    clock = time.perf_counter
    for k in range(n):
        x = states[k].copy()
        t0 = clock()
        u = controller(k, x)
        step_times[k] = clock() - t0
        u = _check_control(k, u)
        u_clipped = scenario.clip_control(u)
        clipped += bool(np.any(u_clipped != u))
        controls[k] = u_clipped
        states[k + 1] = step(states[k], u_clipped, scenario.dt, w[k])
    refs = scenario.references(np.arange(n + 1))
    return Result(
        scenario=scenario,
        states=states,
        controls=controls,
        refs=refs,
        step_times=step_times,
        clipped=clipped,
        seed=seed,
    )
