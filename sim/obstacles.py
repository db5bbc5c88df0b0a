"""Moving obstacles: discs of fixed radius whose centre follows a known trajectory.

A :class:`MovingObstacle` is a radius and a path; the path gives the disc's centre at step
``k`` (an int or an integer array, vectorised like a reference):

* :class:`LinearPath` — constant velocity, ``start + k * dt * velocity``, optionally
  bouncing off the box (closed form, no loop over steps);
* a :class:`sim.Waypoints` path — the centre is ``path(k)[:2]`` (its ``dt`` must be the
  scenario's);
* any callable ``centre(k) -> (x, y)`` — (2,) for an int ``k``, (n, 2) for an array of n.

The motion is known exactly: the simulator, the metrics, the CEC and the certification use
the disc where it is at each step. A :class:`sim.Scenario` validates its moving obstacles
(``Scenario(moving_obstacles=[...])``) over every step a run can ask for.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.references import Waypoints
from sim.validation import (
    COORDINATE_LIMIT,
    WrongTypeError,
    check_array,
    check_bool,
    check_number,
    float_array,
)

__all__ = ["MAX_MOVING_OBSTACLES", "LinearPath", "MovingObstacle", "path_centres"]

#: Largest number of moving obstacles in a scenario: each adds one QP row per predicted
#: step to the CEC and one disc per step to every clearance (checked before conversion).
MAX_MOVING_OBSTACLES = 100


def _integer_steps(k: ArrayLike) -> NDArray[np.int64]:
    k_arr = np.asarray(k)
    if k_arr.dtype.kind not in "iu":
        raise TypeError(f"k must be an int or an integer array (step indices), got {k!r}")
    return k_arr.astype(np.int64, copy=False)


def _triangle(u: NDArray[np.float64], lo: float, hi: float) -> NDArray[np.float64]:
    """``u`` folded into [lo, hi] by reflection at both ends (a triangle wave), closed form."""
    span = hi - lo
    if span <= 0.0:
        return np.full_like(u, lo)
    m = np.mod(u - lo, 2.0 * span)
    return lo + (span - np.abs(m - span))


@dataclass(frozen=True, eq=False)
class LinearPath:
    """A centre moving at constant velocity: ``start + k * dt * velocity`` at step ``k``.

    Parameters
    ----------
    start : array_like, shape (2,)
        The centre at step 0, in metres.
    velocity : array_like, shape (2,)
        Velocity in m/s (the step is the scenario's ``dt``).
    bounce : bool
        False (default): straight on. True: each velocity component reflects where the disc
        meets the box (the centre stays within ``[xmin + r, xmax − r]`` and alike in y), a
        closed-form triangle wave in k; the disc must then start inside the box.

    Raises
    ------
    ValueError
        For a ``start`` or ``velocity`` that is not 2 finite numbers within
        ±:data:`~sim.validation.COORDINATE_LIMIT`.
    TypeError
        If ``bounce`` is not a bool.
    """

    start: tuple[float, float]
    velocity: tuple[float, float]
    bounce: bool = False

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name in ("start", "velocity"):
            value = check_array(name, getattr(self, name), (2,))
            if np.max(np.abs(value)) > COORDINATE_LIMIT:
                raise ValueError(
                    f"{name} must lie within +-COORDINATE_LIMIT = {COORDINATE_LIMIT:g}, "
                    f"got {value.tolist()}"
                )
            set_(self, name, (float(value[0]), float(value[1])))
        set_(self, "bounce", check_bool("bounce", self.bounce))

    def centres(
        self,
        k: ArrayLike,
        dt: float,
        bounds: tuple[float, float, float, float] | None = None,
        radius: float = 0.0,
    ) -> NDArray[np.float64]:
        """Centres at step(s) ``k``, shape (..., 2) (vectorised, closed form); the arguments
        as for :func:`path_centres` (``bounds`` is needed when ``bounce``)."""
        t = _integer_steps(k).astype(float)[..., None] * float(dt)
        raw = np.asarray(self.start) + t * np.asarray(self.velocity)
        if not self.bounce:
            return raw
        if bounds is None:
            raise ValueError("bounds must be given for a bouncing LinearPath, got None")
        xmin, xmax, ymin, ymax = bounds
        out = np.empty_like(raw)
        out[..., 0] = _triangle(raw[..., 0], xmin + radius, xmax - radius)
        out[..., 1] = _triangle(raw[..., 1], ymin + radius, ymax - radius)
        return out


@dataclass(frozen=True, eq=False)
class MovingObstacle:
    """A disc of fixed ``radius`` whose centre follows ``path``.

    Parameters
    ----------
    radius : float
        In metres, finite and > 0.
    path : LinearPath, sim.Waypoints or callable
        The centre's trajectory (see the module docstring); a callable ``centre(k)``
        returns (2,) for an int and (n, 2) for an integer array of n steps.

    Raises
    ------
    ValueError
        For a radius that is not a finite number > 0 (or beyond the coordinate limit).
    TypeError
        For a path that is none of the above.
    """

    radius: float
    path: Any

    def __post_init__(self) -> None:
        radius = check_number("radius", self.radius, 0.0, COORDINATE_LIMIT, low_open=True)
        object.__setattr__(self, "radius", radius)
        if not isinstance(self.path, (LinearPath, Waypoints)) and not callable(self.path):
            raise TypeError(
                "path must be a sim.LinearPath, a sim.Waypoints or a callable centre(k) -> "
                f"(x, y), got {type(self.path).__name__} {self.path!r}"
            )

    def centres(
        self, k: ArrayLike, dt: float, bounds: tuple[float, float, float, float] | None = None
    ) -> NDArray[np.float64]:
        """The disc's centre at step(s) ``k``, shape (..., 2) (see :func:`path_centres`)."""
        return path_centres(self.path, k, dt, bounds, self.radius)


def path_centres(
    path: LinearPath | Waypoints | Callable,
    k: ArrayLike,
    dt: float,
    bounds: tuple[float, float, float, float] | None = None,
    radius: float = 0.0,
) -> NDArray[np.float64]:
    """The centre of ``path`` at step(s) ``k``, as floats of shape ``np.shape(k) + (2,)``.

    Parameters
    ----------
    path : LinearPath, sim.Waypoints or callable
    k : int or integer array
        Step indices.
    dt : float
        Seconds per step, the scenario's (used by a :class:`LinearPath`).
    bounds : (xmin, xmax, ymin, ymax), optional
        The box a bouncing :class:`LinearPath` reflects off.
    radius : float
        The disc's radius, m (a bouncing path reflects at the box less it).

    Raises
    ------
    TypeError
        If ``k`` is not an int or an integer array.
    ValueError
        If a callable's output does not have the shape (..., 2) or is not numeric.
    """
    k_arr = _integer_steps(k)
    if isinstance(path, LinearPath):
        return path.centres(k_arr, dt, bounds, radius)
    if isinstance(path, Waypoints):
        return np.asarray(path(k_arr), dtype=float)[..., :2]
    raw = path(k_arr)
    out = float_array(raw)
    if out is None:
        raise WrongTypeError(f"path(k) must return numbers (x, y), got {raw!r:.120}")
    if out.shape != (*k_arr.shape, 2):
        raise ValueError(
            f"path(k) for k of shape {k_arr.shape} must return shape {(*k_arr.shape, 2)}, "
            f"got shape {out.shape}"
        )
    return out
