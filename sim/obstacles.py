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

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.references import PeriodicReference, Waypoints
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


#: Largest step index a path is asked for, :data:`sim.scenario.MAX_STEP_INDEX` (k plus a
#: horizon stays within numpy's int64; an unsigned index beyond it would wrap negative).
_MAX_STEP_INDEX = 2**62


def _short(value: Any) -> str:
    """``repr(value)``, cut to 120 characters (an array of steps can be long)."""
    text = repr(value)
    return text if len(text) <= 120 else text[:120] + "..."


def _integer_steps(k: ArrayLike) -> NDArray[np.int64]:
    """``k`` as int64 step indices in [0, 2**62] (TypeError or ValueError naming it)."""
    k_arr = np.asarray(k)
    if k_arr.dtype.kind not in "iu" or isinstance(k, (bool, np.bool_)):
        raise TypeError(f"k must be an int or an integer array (step indices), got {_short(k)}")
    if k_arr.size and (k_arr.min() < 0 or k_arr.max() > _MAX_STEP_INDEX):
        raise ValueError(f"k must be step indices in [0, 2**62], got {_short(k)}")
    return k_arr.astype(np.int64, copy=False)


def _bounce_box(bounds: Any, radius: Any) -> tuple[tuple[float, float], tuple[float, float]]:
    """The ranges ``(xmin + r, xmax - r), (ymin + r, ymax - r)`` a bouncing centre folds
    into, ``bounds`` and ``radius`` checked (ValueError or TypeError naming them)."""
    if bounds is None:
        raise ValueError("bounds must be given for a bouncing LinearPath, got None")
    if type(bounds) is tuple and len(bounds) == 4 and all(type(v) is float for v in bounds):
        box = bounds  # a scenario's (validated) bounds: the hot path
    else:
        box = tuple(check_array("bounds", bounds, (4,), what="(xmin, xmax, ymin, ymax)").tolist())
    xmin, xmax, ymin, ymax = box
    r = check_number("radius", radius, 0.0)
    if not (xmin + r <= xmax - r and ymin + r <= ymax - r):  # False for a NaN too
        raise ValueError(
            f"bounds must be finite and hold a bouncing disc of radius {r!r} (xmin + r <= "
            f"xmax - r and ymin + r <= ymax - r), got bounds {list(box)}"
        )
    if not math.isfinite(xmax - xmin + ymax - ymin):
        raise ValueError(f"bounds must be finite, got {list(box)}")
    return (xmin + r, xmax - r), (ymin + r, ymax - r)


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
        dt = check_number("dt", dt, 0.0, low_open=True)
        box = _bounce_box(bounds, radius) if self.bounce else None
        t = _integer_steps(k).astype(float)[..., None] * dt
        raw = np.asarray(self.start) + t * np.asarray(self.velocity)
        if box is None:
            return raw
        out = np.empty_like(raw)
        out[..., 0] = _triangle(raw[..., 0], *box[0])
        out[..., 1] = _triangle(raw[..., 1], *box[1])
        return out


def _check_path(path: Any) -> None:
    """Raise a TypeError naming ``path`` unless it is a path of centres: a
    :class:`LinearPath` or :class:`sim.Waypoints` instance, or a callable ``centre(k)``. A
    class (``sim.LinearPath`` itself) is callable but makes paths; a periodic reference
    (``sim.Circle()``) gives (x, y, theta), not a centre (x, y)."""
    what = "path must be a sim.LinearPath, a sim.Waypoints or a callable centre(k) -> (x, y)"
    if isinstance(path, type):
        raise TypeError(f"{what} (an instance, not a class), got the class {path.__name__}")
    if isinstance(path, PeriodicReference):
        raise TypeError(
            f"{what}, got the reference {path!r}, which gives (x, y, theta) at k: for a disc "
            "going round it, use sim.Waypoints(...) or a callable returning its (x, y)"
        )
    if not isinstance(path, (LinearPath, Waypoints)) and not callable(path):
        raise TypeError(f"{what}, got {type(path).__name__} {_short(path)}")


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
        For a path that is none of the above: a class (``sim.LinearPath`` itself) or a
        periodic reference such as ``sim.Circle()`` (its (x, y, theta) is no centre) too.
    """

    radius: float
    path: Any

    def __post_init__(self) -> None:
        radius = check_number("radius", self.radius, 0.0, COORDINATE_LIMIT, low_open=True)
        object.__setattr__(self, "radius", radius)
        _check_path(self.path)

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
        If ``k`` holds a step outside [0, 2**62], ``dt`` is not a finite number > 0, a
        bouncing path's ``bounds`` are not (xmin, xmax, ymin, ymax) with room for a disc of
        ``radius`` (a finite number >= 0), or a callable's output does not have the shape
        (..., 2), is not numeric or is not finite (the message names the first such step).
    """
    k_arr = _integer_steps(k)
    dt = check_number("dt", dt, 0.0, low_open=True)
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
    finite = np.isfinite(out).all(axis=-1)
    if not finite.all():
        first = np.argwhere(~finite)[0]
        step = int(k_arr[tuple(first)]) if k_arr.ndim else int(k_arr)
        where = out[tuple(first)] if k_arr.ndim else out
        raise ValueError(
            f"path(k) must return finite centres, got {where.tolist()} at step k={step} "
            f"({np.count_nonzero(~finite)} of {finite.size} steps not finite)"
        )
    return out
