"""Reference trajectories: callables mapping step indices to (x, y, heading).

A reference is any callable ``ref(k)`` taking an int or an integer array and returning a
(3,) or (n, 3) float array of (x, y, theta), with an attribute ``period`` (int number of
steps after which it repeats, or None). The classes here are periodic closed curves whose
heading is the direction of the curve's analytic velocity.
"""

from __future__ import annotations

import warnings
from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.validation import check_array, check_bool, check_int, check_number

__all__ = ["Circle", "Lemniscate", "Lissajous", "PeriodicReference", "Waypoints"]


class PeriodicReference(ABC):
    """A closed curve traversed once every ``period`` steps.

    Subclasses give the position and its derivative as functions of the phase
    ``s = 2 pi k / period``; the heading is the direction of the velocity. The curve is
    defined in steps, not seconds: the scenario's ``dt`` sets how fast it is traversed.
    The ``dt`` argument of the subclasses is deprecated and ignored (a DeprecationWarning);
    it is still validated so that a wrong value is not silently taken.
    """

    def __init__(self, period: int, center: tuple[float, float], dt: float | None = None) -> None:
        if dt is not None:
            check_number("dt", dt, 0.0, low_open=True)
            warnings.warn(
                f"{type(self).__name__}(dt=...) is ignored: a reference is defined in steps "
                "and the scenario's dt sets the time; the argument will be removed",
                DeprecationWarning,
                stacklevel=3,
            )
        self.period = check_int("period", period, 2)
        self.center = check_array("center", center, (2,))
        self.center.setflags(write=False)

    @abstractmethod
    def _curve(self, s: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Return (x, y, dx/ds, dy/ds) relative to the centre at phases ``s``."""

    def __call__(self, k: ArrayLike) -> NDArray[np.float64]:
        k_arr = np.asarray(k)
        if not np.issubdtype(k_arr.dtype, np.integer):
            raise TypeError(f"k must be an int or an integer array, got dtype {k_arr.dtype}")
        s = 2.0 * np.pi * (k_arr % self.period) / self.period
        x, y, dx, dy = self._curve(s)
        out = np.stack([x + self.center[0], y + self.center[1], np.arctan2(dy, dx)], axis=-1)
        return out

    def __repr__(self) -> str:
        fields = ", ".join(f"{k}={v!r}" for k, v in self._params().items())
        return f"{type(self).__name__}({fields})"

    def _params(self) -> dict:
        return {"period": self.period, "center": tuple(self.center.tolist())}


class Lissajous(PeriodicReference):
    """The course's Lissajous curve.

    ``x = A sin(s + delta)``, ``y = B sin(ratio s)`` with the phase
    ``s = 2 pi (k mod period) / period``. The defaults are the course's: A = B = 2,
    period 100 steps (50 s at the course's dt of 0.5 s), ratio 3, delta = pi/2.
    """

    def __init__(
        self,
        A: float = 2.0,
        B: float = 2.0,
        period: int = 100,
        ratio: int = 3,
        delta: float = np.pi / 2,
        dt: float | None = None,
        center: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        super().__init__(period, center, dt)
        self.A = check_number("A", A, 0.0, low_open=True)
        self.B = check_number("B", B, 0.0, low_open=True)
        self.ratio = check_int("ratio", ratio, 1)
        self.delta = check_number("delta", delta)

    def _curve(self, s):
        b = self.ratio
        x = self.A * np.sin(s + self.delta)
        y = self.B * np.sin(b * s)
        return x, y, self.A * np.cos(s + self.delta), self.B * b * np.cos(b * s)

    def _params(self) -> dict:
        extra = {"A": self.A, "B": self.B, "ratio": self.ratio, "delta": self.delta}
        return {**extra, **super()._params()}


class Circle(PeriodicReference):
    """A circle of ``radius`` traversed counter-clockwise (or clockwise) once per period."""

    def __init__(
        self,
        radius: float = 2.0,
        period: int = 100,
        dt: float | None = None,
        center: tuple[float, float] = (0.0, 0.0),
        clockwise: bool = False,
    ) -> None:
        super().__init__(period, center, dt)
        self.radius = check_number("radius", radius, 0.0, low_open=True)
        self.clockwise = check_bool("clockwise", clockwise)

    def _curve(self, s):
        sign = -1.0 if self.clockwise else 1.0
        r = self.radius
        return (
            r * np.cos(sign * s),
            r * np.sin(sign * s),
            -sign * r * np.sin(sign * s),
            sign * r * np.cos(sign * s),
        )

    def _params(self) -> dict:
        return {"radius": self.radius, "clockwise": self.clockwise, **super()._params()}


class Lemniscate(PeriodicReference):
    """Bernoulli's lemniscate (a figure eight) of half-width ``A``.

    ``x = A cos s / (1 + sin^2 s)``, ``y = A sin s cos s / (1 + sin^2 s)``.
    """

    def __init__(
        self,
        A: float = 2.5,
        period: int = 120,
        dt: float | None = None,
        center: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        super().__init__(period, center, dt)
        self.A = check_number("A", A, 0.0, low_open=True)

    def _curve(self, s):
        sin, cos = np.sin(s), np.cos(s)
        d = 1.0 + sin**2
        x = self.A * cos / d
        y = self.A * sin * cos / d
        dx = -self.A * sin * (2.0 + cos**2) / d**2
        dy = self.A * (np.cos(2 * s) * d - 2.0 * sin**2 * cos**2) / d**2
        return x, y, dx, dy

    def _params(self) -> dict:
        return {"A": self.A, **super()._params()}


_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(16)


class Waypoints:
    """A smooth path through user-given (x, y) points, traversed at constant speed.

    The points are joined by a C² cubic spline (:class:`scipy.interpolate.CubicSpline`,
    parametrised by the cumulative chord length; periodic boundary conditions when
    ``closed``, not-a-knot otherwise). The spline is then re-parametrised by arc length:
    the length is integrated by 16-point Gauss–Legendre quadrature on every spline piece
    and inverted by Newton's method, so that step ``k`` lies at arc length
    ``k · length / period`` (closed) or ``min(k · speed · dt, length)`` (open). The
    heading is the direction of the spline's tangent.

    A closed path repeats every ``period`` steps, the whole number of steps nearest to
    ``length / (speed · dt)`` (so the speed actually driven, :attr:`step_speed`, differs
    from ``speed`` by at most half a step per lap). An open path has ``period = None``;
    it starts at the first point, stops at the last one and holds it (with the end's
    tangent heading) from step :attr:`end_step` on.

    Parameters
    ----------
    points : array_like, shape (n, 2)
        The (x, y) points, n >= 3 distinct. For a closed path the last point may repeat
        the first (it is then dropped); other consecutive repeats are refused.
    speed : float
        Speed along the path in m/s, > 0. A :class:`~sim.Scenario` refuses a path faster
        than its ``v_range[1]``.
    dt : float
        Time step in seconds, > 0 (the scenario's).
    closed : bool
        A closed loop (default) or an open path that stops at its end.

    Raises
    ------
    ValueError
        Naming the parameter and the value, for fewer than 3 distinct points, repeated
        consecutive points, non-finite numbers, a wrong shape, ``speed`` or ``dt`` <= 0,
        or a closed path shorter than 3 steps.
    """

    def __init__(
        self,
        points: ArrayLike,
        speed: float = 0.5,
        dt: float = 0.5,
        closed: bool = True,
    ) -> None:
        from scipy.interpolate import CubicSpline

        try:
            pts = np.array(points, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"points must be an (n, 2) array of (x, y), got {points!r}") from None
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(
                f"points must have shape (n, 2) of (x, y), got shape {pts.shape}: {points!r}"
            )
        if not np.all(np.isfinite(pts)):
            raise ValueError(f"points must be finite, got {pts.tolist()}")
        if not isinstance(closed, (bool, np.bool_)):
            raise ValueError(f"closed must be a bool, got {closed!r}")
        self.closed = bool(closed)
        self.speed = check_number("speed", speed, 0.0, low_open=True)
        self.dt = check_number("dt", dt, 0.0, low_open=True)
        if self.closed and len(pts) > 1 and np.array_equal(pts[0], pts[-1]):
            pts = pts[:-1]
        chords = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if self.closed and np.array_equal(pts[0], pts[-1]):
            raise ValueError(
                f"points must not repeat consecutively, got the closing point {pts[0].tolist()} "
                "twice at the end of a closed path"
            )
        if np.any(chords == 0):
            i = int(np.flatnonzero(chords == 0)[0])
            raise ValueError(
                f"points must not repeat consecutively, got points[{i}] == points[{i + 1}] "
                f"== {pts[i].tolist()}"
            )
        if len(np.unique(pts, axis=0)) < 3:
            raise ValueError(f"points must hold at least 3 distinct points, got {pts.tolist()}")
        self.points = pts
        self.points.setflags(write=False)

        knots_pts = np.vstack([pts, pts[:1]]) if self.closed else pts
        knots = np.concatenate(
            [[0.0], np.cumsum(np.linalg.norm(np.diff(knots_pts, axis=0), axis=1))]
        )
        self._spline = CubicSpline(
            knots, knots_pts, bc_type="periodic" if self.closed else "not-a-knot"
        )
        self._velocity = self._spline.derivative()
        self._knots = knots
        # With the chord-length parameter the spline's speed is about 1; where it nearly
        # vanishes the path doubles back on itself (a cusp) and has no heading.
        fine = knots[:-1, None] + np.diff(knots)[:, None] * np.linspace(0.0, 1.0, 65)
        spline_speed = np.linalg.norm(self._velocity(fine), axis=-1)
        if spline_speed.min() < 1e-2:
            i = int(np.argmin(spline_speed.min(axis=1)))
            raise ValueError(
                "points must not double back on themselves: the spline through them stops "
                f"(a cusp) between points[{i}] = {knots_pts[i].tolist()} and the next one "
                f"{knots_pts[i + 1].tolist()}; spread the points or add some"
            )
        # arc length at each knot: Gauss-Legendre on every piece (a cubic's speed is smooth)
        self._knot_arc = np.concatenate([[0.0], np.cumsum(self._arc(knots[:-1], knots[1:]))])
        self.length = float(self._knot_arc[-1])

        steps_exact = self.length / (self.speed * self.dt)
        if self.closed:
            period = int(np.rint(steps_exact))
            if period < 3:
                raise ValueError(
                    f"a closed path must take at least 3 steps per lap: length "
                    f"{self.length:.4g} m at speed {self.speed:g} m/s and dt {self.dt:g} s "
                    f"gives {steps_exact:.3g} steps"
                )
            self.period: int | None = period
            self.step_speed = self.length / (period * self.dt)
            arc = np.arange(period) * (self.length / period)
        else:
            self.period = None
            self.step_speed = self.speed
            self.end_step = int(np.ceil(steps_exact - 1e-9))
            arc = np.minimum(np.arange(self.end_step + 1) * self.speed * self.dt, self.length)
        t = self._invert(arc)
        xy = self._spline(t)
        d = self._velocity(t)
        table = np.column_stack([xy, np.arctan2(d[:, 1], d[:, 0])])
        table.setflags(write=False)
        self._table = table

    @property
    def max_speed(self) -> float:
        """The speed the reference moves at, m/s (checked against ``v_range[1]``)."""
        return self.step_speed

    def _arc(self, a: NDArray, b: NDArray) -> NDArray[np.float64]:
        """Arc length of the spline between parameters ``a`` and ``b`` (same piece)."""
        half = 0.5 * (b - a)
        t = (0.5 * (a + b))[..., None] + half[..., None] * _GAUSS_NODES
        speed = np.linalg.norm(self._velocity(t), axis=-1)
        return half * (speed @ _GAUSS_WEIGHTS)

    def _invert(self, arc: NDArray) -> NDArray[np.float64]:
        """Spline parameters at arc lengths ``arc`` (Newton on each piece, vectorised)."""
        piece = np.clip(
            np.searchsorted(self._knot_arc, arc, side="right") - 1, 0, len(self._knots) - 2
        )
        t0, t1 = self._knots[piece], self._knots[piece + 1]
        s0, s1 = self._knot_arc[piece], self._knot_arc[piece + 1]
        t = t0 + (arc - s0) / (s1 - s0) * (t1 - t0)
        for _ in range(50):
            residual = s0 + self._arc(t0, t) - arc
            speed = np.linalg.norm(self._velocity(t), axis=-1)
            t = np.clip(t - residual / speed, t0, t1)
            if np.max(np.abs(residual), initial=0.0) < 1e-12 * max(self.length, 1.0):
                break
        return t

    def __call__(self, k: ArrayLike) -> NDArray[np.float64]:
        k_arr = np.asarray(k)
        if not np.issubdtype(k_arr.dtype, np.integer):
            raise TypeError(f"k must be an int or an integer array, got dtype {k_arr.dtype}")
        if self.period is not None:
            index = k_arr % self.period
        else:
            index = np.clip(k_arr, 0, self.end_step)
        return self._table[index]

    def __repr__(self) -> str:
        return (
            f"Waypoints(points={self.points.tolist()!r}, speed={self.speed!r}, "
            f"dt={self.dt!r}, closed={self.closed!r})"
        )
