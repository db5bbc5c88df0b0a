"""Reference trajectories: callables mapping step indices to (x, y, heading).

A reference is any callable ``ref(k)`` taking an int or an integer array and returning a
(3,) or (n, 3) float array of (x, y, theta), with an attribute ``period`` (int number of
steps after which it repeats, or None). The classes here are periodic closed curves whose
heading is the direction of the curve's analytic velocity.
"""

from __future__ import annotations

import math
import warnings
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.validation import (
    COORDINATE_LIMIT,
    check_array,
    check_bool,
    check_instance,
    check_int,
    check_number,
)

__all__ = [
    "MAX_PERIOD",
    "MAX_WAYPOINTS",
    "REFERENCE_TYPES",
    "WAYPOINT_MAX_LENGTH_RATIO",
    "WAYPOINT_MIN_GAP",
    "WAYPOINT_MIN_GAP_M",
    "Circle",
    "Lemniscate",
    "Lissajous",
    "PeriodicReference",
    "Waypoints",
]

#: Largest number of steps of a reference: a periodic reference's ``period`` and the steps
#: of a :class:`Waypoints` path (its period, or its ``end_step`` + 1), checked before
#: anything is allocated (a table of 10^6 steps is 24 MB). Equal to
#: :data:`sim.scenario.MAX_STEPS`.
MAX_PERIOD = 1_000_000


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
        if self.period > MAX_PERIOD:
            raise ValueError(
                f"period must be an int <= MAX_PERIOD = {MAX_PERIOD} "
                f"(sim.references.MAX_PERIOD), got {period!r}"
            )
        self.center = check_array("center", center, (2,)) + 0.0  # no negative zero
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

    def to_dict(self) -> dict[str, Any]:
        """The reference as plain data, ``{"type": KIND, **keyword arguments}``.

        ``from_dict(to_dict())`` builds an equal reference; a scenario file's
        ``[reference]`` table holds exactly this (:meth:`sim.Scenario.save`).
        """
        params = self._params()
        params["center"] = list(params["center"])
        return {"type": self.KIND, **params}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PeriodicReference:
        """The reference of :meth:`to_dict`'s data (its ``type`` must be this class's)."""
        return _from_dict(cls, data)


class Lissajous(PeriodicReference):
    """The course's Lissajous curve.

    ``x = A sin(s + delta)``, ``y = B sin(ratio s)`` with the phase
    ``s = 2 pi (k mod period) / period``. The defaults are the course's: A = B = 2,
    period 100 steps (50 s at the course's dt of 0.5 s), ratio 3, delta = pi/2.
    """

    KIND: ClassVar[str] = "lissajous"  #: its ``type`` in :meth:`to_dict` and scenario files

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
        self.delta = check_number("delta", delta) + 0.0  # no negative zero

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

    KIND: ClassVar[str] = "circle"  #: its ``type`` in :meth:`to_dict` and scenario files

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

    KIND: ClassVar[str] = "lemniscate"  #: its ``type`` in :meth:`to_dict` and scenario files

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

#: Largest number of points of a :class:`Waypoints` path (checked before the points are
#: converted): a path needs far fewer points than steps, and 10^4 points build in well
#: under a second.
MAX_WAYPOINTS = 10_000

#: Smallest distance between consecutive points of a :class:`Waypoints` path (and, when it
#: is closed, between the last and the first), relative to the longest such distance;
#: closer points make the spline ill-conditioned (a gap of 1e-10 m in a 1 m path gave a
#: spline 11.6 km long). See also :data:`WAYPOINT_MIN_GAP_M`.
WAYPOINT_MIN_GAP = 1e-6

#: Smallest distance in metres between consecutive points of a :class:`Waypoints` path.
WAYPOINT_MIN_GAP_M = 1e-9

#: Largest ratio of a :class:`Waypoints` spline's length to the length of the polygon
#: through its points (a spline through well-spaced points is at most a few tenths longer).
WAYPOINT_MAX_LENGTH_RATIO = 100.0

# Smallest speed of the chord-length parametrised spline (about 1 on a smooth path): below
# it the path doubles back on itself (a cusp) and has no heading there.
_MIN_SPLINE_SPEED = 1e-2
# Relative accuracy of the arc length of every piece of the adaptive Gauss-Legendre table,
# and the depth and size bounds of its bisection.
_ARC_RTOL = 1e-12
_ARC_MAX_LEVELS = 40
_ARC_MAX_INTERVALS_PER_PIECE = 256
# Relative tolerance of the inversion of the arc length (times max(length, 1)).
_INVERT_RTOL = 1e-12


def _short(value) -> str:
    if isinstance(value, np.ndarray):
        shown = value.reshape(-1)[:40].tolist()
        return f"an array of shape {value.shape}: {shown}{'...' if value.size > 40 else ''}"
    if isinstance(value, (list, tuple)) and len(value) > 40:
        value = value[:40]  # the first rows are enough to see what is wrong
    try:
        text = repr(value)
    except (RecursionError, ValueError):  # pragma: no cover - a pathological repr
        text = f"<{type(value).__name__}>"
    return text if len(text) <= 200 else text[:200] + "..."


def _waypoint_array(points: ArrayLike) -> NDArray[np.float64]:
    """``points`` as a finite (n, 2) float array of at most MAX_WAYPOINTS rows (or raise)."""

    def bad() -> ValueError:
        return ValueError(f"points must be an (n, 2) array of (x, y) numbers, got {_short(points)}")

    if isinstance(points, (str, bytes, dict, set)):
        raise bad()
    try:
        count = len(points)  # type: ignore[arg-type]
    except TypeError:
        count = None
    if count is not None and count > MAX_WAYPOINTS:
        raise ValueError(
            f"points must hold at most MAX_WAYPOINTS = {MAX_WAYPOINTS} points "
            f"(sim.references.MAX_WAYPOINTS), got {count}"
        )
    try:
        raw = np.asarray(points)
    except (TypeError, ValueError, RecursionError, OverflowError):
        raise bad() from None
    if raw.size == 0:
        raise ValueError(f"points must hold at least 3 distinct points, got {_short(points)}")
    if raw.dtype.kind not in "iuf":
        raise bad()
    if not isinstance(points, np.ndarray) and raw.size <= 2 * MAX_WAYPOINTS:
        # numpy silently turns a bool among numbers into 0 or 1
        boxed = np.asarray(points, dtype=object)
        if any(isinstance(v, (bool, np.bool_)) for v in boxed.flat):
            raise ValueError(f"points must be numbers, not booleans, got {_short(points)}")
    if raw.ndim != 2 or raw.shape[1] != 2:
        raise ValueError(
            f"points must have shape (n, 2) of (x, y), got shape {raw.shape}: {_short(points)}"
        )
    if len(raw) > MAX_WAYPOINTS:
        raise ValueError(
            f"points must hold at most MAX_WAYPOINTS = {MAX_WAYPOINTS} points "
            f"(sim.references.MAX_WAYPOINTS), got {len(raw)}"
        )
    pts = raw.astype(float)
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"points must be finite, got {_short(pts.tolist())}")
    if np.max(np.abs(pts)) > COORDINATE_LIMIT:
        i = int(np.argmax(np.max(np.abs(pts), axis=1)))
        raise ValueError(
            f"points must lie within +-COORDINATE_LIMIT = {COORDINATE_LIMIT:g} m "
            f"(sim.validation.COORDINATE_LIMIT), got points[{i}] = {pts[i].tolist()}"
        )
    # + 0.0: a negative zero becomes 0.0 (every other value bit for bit), so that a path, its
    # scenario's fingerprint and its saved file do not depend on the sign of a zero
    return pts + 0.0


class Waypoints:
    """A smooth path through user-given (x, y) points, traversed at constant speed.

    The points are joined by a C² cubic spline (:class:`scipy.interpolate.CubicSpline`,
    parametrised by the cumulative chord length; periodic boundary conditions when
    ``closed``, not-a-knot otherwise). The spline is then re-parametrised by arc length:
    the length is integrated by adaptive 16-point Gauss–Legendre quadrature (every spline
    piece is bisected until the rule agrees with its two halves to 1e-12 relative) and
    inverted by a bracketed Newton iteration to 1e-12 of the length, so that step ``k``
    lies at arc length ``k · length / period`` (closed) or ``min(k · speed · dt,
    length)`` (open). The heading is the direction of the spline's tangent.

    Every step therefore covers the arc length ``step_speed · dt``, to about 1e-12 of the
    path's length (an open path's last step, which ends at the last point, is shorter). The
    straight-line distance between two consecutive steps is shorter than the arc on a
    bend, by the fraction ``(step_speed · dt · κ)² / 24`` for a curvature ``κ``.

    A closed path repeats every ``period`` steps, the whole number of steps nearest to
    ``length / (speed · dt)``, so the speed actually driven, :attr:`step_speed`, differs
    from ``speed`` by at most half a step per lap: by at most ``1 / (2 period)``
    relative. When that exceeds 1 % (fewer than 50 steps per lap) a ``UserWarning``
    says so. An open path has ``period = None`` and ``step_speed = speed``; it starts at
    the first point, stops at the last one and holds it (with the end's tangent heading)
    from step :attr:`end_step` on.

    Parameters
    ----------
    points : array_like, shape (n, 2)
        The (x, y) points, 3 <= n <= :data:`MAX_WAYPOINTS` distinct numbers (not bools or
        strings) within ±:data:`~sim.validation.COORDINATE_LIMIT`. For a closed path the
        last point may repeat the first exactly (it is then dropped). Consecutive points
        (and the last and the first of a closed path) must be at least
        ``max(WAYPOINT_MIN_GAP × the longest such distance, WAYPOINT_MIN_GAP_M)`` apart
        (1e-6 relative, 1e-9 m): closer points are refused, not dropped.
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
        Naming the parameter and the value, for fewer than 3 distinct points, more than
        :data:`MAX_WAYPOINTS`, points that are not numbers (strings, bools), a wrong shape,
        non-finite numbers or coordinates beyond the limit, consecutive points that repeat
        or are closer than the tolerance above (the message names the two indices and the
        distance), a path that doubles back on itself (a cusp), a spline more than
        :data:`WAYPOINT_MAX_LENGTH_RATIO` times longer than its polygon, ``speed`` or
        ``dt`` not a finite number > 0 or a step ``speed · dt`` that underflows to 0 or
        overflows, a closed path shorter than 3 steps, or a path of more than
        :data:`MAX_PERIOD` steps (checked before the table is allocated).
    """

    KIND: ClassVar[str] = "waypoints"  #: its ``type`` in :meth:`to_dict` and scenario files

    def to_dict(self) -> dict[str, Any]:
        """The path as plain data, ``{"type": "waypoints", "points", "speed", "closed", "dt"}``.

        ``from_dict(to_dict())`` builds the same path (the points as given, without a
        closed path's repeated closing point).
        """
        return {
            "type": self.KIND,
            "points": self.points.tolist(),
            "speed": self.speed,
            "closed": self.closed,
            "dt": self.dt,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Waypoints:
        """The path of :meth:`to_dict`'s data (its ``type`` must be ``"waypoints"``)."""
        return _from_dict(cls, data)

    def __init__(
        self,
        points: ArrayLike,
        speed: float = 0.5,
        dt: float = 0.5,
        closed: bool = True,
    ) -> None:
        from scipy.interpolate import CubicSpline

        pts = _waypoint_array(points)
        if not isinstance(closed, (bool, np.bool_)):
            raise ValueError(f"closed must be a bool, got {closed!r}")
        self.closed = bool(closed)
        self.speed = check_number("speed", speed, 0.0, low_open=True)
        self.dt = check_number("dt", dt, 0.0, low_open=True)
        step = self.speed * self.dt
        if not (step > 0.0 and math.isfinite(step)):
            raise ValueError(
                f"speed * dt must be a positive finite distance per step, got speed "
                f"{speed!r} m/s and dt {dt!r} s (speed * dt = {step!r} m)"
            )
        pts = self._distinct_points(pts)
        self._check_gaps(pts)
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
        self._check_cusps(knots_pts)
        self._build_arc_table()
        self.length = float(self._knot_arc[-1])
        if not self.length <= WAYPOINT_MAX_LENGTH_RATIO * knots[-1]:
            raise ValueError(
                f"points give a spline {self.length:.4g} m long, more than "
                f"WAYPOINT_MAX_LENGTH_RATIO = {WAYPOINT_MAX_LENGTH_RATIO:g} times the "
                f"{knots[-1]:.4g} m of the polygon through them; spread the points"
            )

        arc = self._step_arcs()
        t = self._invert(arc)
        xy = self._spline(t)
        d = self._velocity(t)
        table = np.column_stack([xy, np.arctan2(d[:, 1], d[:, 0])])
        table.setflags(write=False)
        self._table = table

    def _distinct_points(self, pts: NDArray[np.float64]) -> NDArray[np.float64]:
        """``pts`` without a closed path's repeated closing point; refuse repeats and < 3 points."""
        if len(pts) < 3:
            raise ValueError(f"points must hold at least 3 distinct points, got {pts.tolist()}")
        n = len(pts)
        if self.closed and np.array_equal(pts[0], pts[-1]):
            pts = pts[:-1]  # the closing point: dropping it keeps the indices of the others
        # repeats among the points kept first: the closing point's message below is only
        # given when the repeat is the closing point's alone (not for [p, p, p])
        same = np.flatnonzero(np.all(pts[1:] == pts[:-1], axis=1))
        if same.size:
            i = int(same[0])
            raise ValueError(
                f"points must not repeat consecutively, got points[{i}] == points[{i + 1}] "
                f"== {pts[i].tolist()}"
            )
        if self.closed and np.array_equal(pts[0], pts[-1]):
            raise ValueError(
                f"points must not repeat consecutively, got the closing point {pts[0].tolist()} "
                f"twice at the end of a closed path (points[{n - 2}] == points[{n - 1}] == "
                "points[0]; give it once)"
            )
        if len(np.unique(pts, axis=0)) < 3:
            raise ValueError(f"points must hold at least 3 distinct points, got {pts.tolist()}")
        return pts

    def _step_arcs(self) -> NDArray[np.float64]:
        """The arc length at each step of a lap (closed) or of the run (open); sets
        ``period``, ``step_speed`` and an open path's ``end_step``."""
        steps_exact = self.length / (self.speed * self.dt)
        if not steps_exact < MAX_PERIOD:
            raise ValueError(
                f"a path of length {self.length:.4g} m at speed {self.speed!r} m/s and dt "
                f"{self.dt!r} s takes {steps_exact:.4g} steps, more than MAX_PERIOD = "
                f"{MAX_PERIOD} (sim.references.MAX_PERIOD); raise speed or dt"
            )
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
            deviation = abs(self.step_speed / self.speed - 1.0)
            if deviation > 0.01:
                warnings.warn(
                    f"Waypoints: the lap of {self.length:.4g} m takes {steps_exact:.4g} "
                    f"steps at speed {self.speed:g} m/s, rounded to a period of {period}: "
                    f"the path is driven at step_speed = {self.step_speed:.6g} m/s, "
                    f"{100 * deviation:.2g} % off the speed asked for",
                    UserWarning,
                    stacklevel=3,
                )
        else:
            self.period = None
            self.step_speed = self.speed
            self.end_step = int(np.ceil(steps_exact - 1e-9))
            arc = np.minimum(np.arange(self.end_step + 1) * self.speed * self.dt, self.length)
        return arc

    def _check_gaps(self, pts: NDArray[np.float64]) -> None:
        """Refuse consecutive points closer than the documented tolerance."""
        ends = np.vstack([pts, pts[:1]]) if self.closed else pts
        diff = np.diff(ends, axis=0)
        gaps = np.hypot(diff[:, 0], diff[:, 1])
        longest = float(gaps.max())
        tol = max(WAYPOINT_MIN_GAP * longest, WAYPOINT_MIN_GAP_M)
        close = np.flatnonzero(gaps < tol)
        if close.size:
            i = int(close[np.argmin(gaps[close])])
            j = (i + 1) % len(pts)
            hint = (
                "; the last point of a closed path may repeat the first exactly (it is then "
                "dropped)"
                if j == 0
                else ""
            )
            raise ValueError(
                f"points must be at least {tol:.3g} m apart (WAYPOINT_MIN_GAP = "
                f"{WAYPOINT_MIN_GAP:g} times the longest distance between consecutive points, "
                f"{longest:.4g} m, and at least WAYPOINT_MIN_GAP_M = {WAYPOINT_MIN_GAP_M:g} m), "
                f"got points[{i}] = {pts[i].tolist()} and points[{j}] = {pts[j].tolist()} "
                f"{gaps[i]:.3g} m apart: merge or spread them{hint}"
            )

    def _check_cusps(self, knots_pts: NDArray[np.float64]) -> None:
        """Refuse a spline whose speed drops below _MIN_SPLINE_SPEED anywhere (exactly)."""
        from scipy.interpolate import PPoly

        # |velocity|^2 is a quartic on every piece: its minimum is at a knot or at a root
        # of its derivative
        c = self._velocity.c  # (3, pieces, 2), highest power first
        square = np.zeros((5, c.shape[1]))
        for i in range(3):
            for j in range(3):
                square[i + j] += np.sum(c[i] * c[j], axis=-1)
        speed2 = PPoly(square, self._knots, extrapolate=False)
        with np.errstate(all="ignore"):
            roots = speed2.derivative().roots(discontinuity=False, extrapolate=False)
        roots = roots[np.isfinite(roots)]
        candidates = np.concatenate([self._knots, roots])
        values = speed2(candidates)
        values = np.where(np.isfinite(values), values, np.inf)
        slowest = int(np.argmin(values))
        if not np.sqrt(max(values[slowest], 0.0)) >= _MIN_SPLINE_SPEED:
            i = int(
                np.clip(
                    np.searchsorted(self._knots, candidates[slowest], side="right") - 1,
                    0,
                    len(self._knots) - 2,
                )
            )
            raise ValueError(
                "points must not double back on themselves: the spline through them stops "
                f"(a cusp) between points[{i}] = {knots_pts[i].tolist()} and the next one "
                f"{knots_pts[i + 1].tolist()}; spread the points or add some"
            )

    def _build_arc_table(self) -> None:
        """Arc length at the knots and at the ends of an adaptive bisection of the pieces.

        Every piece is split in halves until 16-point Gauss-Legendre on an interval agrees
        with the sum over its two halves to ``_ARC_RTOL``; an interval keeps its own rule's
        value, so that the arc length within it (``self._arc(a, t)``) is continuous at its
        ends. A piece that needs no split keeps exactly the previous release's value.
        """
        knots = self._knots
        n_pieces = len(knots) - 1
        a, b = knots[:-1], knots[1:]
        whole = self._arc(a, b)
        kept_a, kept_b, kept_arc = [], [], []
        budget = _ARC_MAX_INTERVALS_PER_PIECE * n_pieces
        for level in range(_ARC_MAX_LEVELS + 1):
            mid = 0.5 * (a + b)
            left, right = self._arc(a, mid), self._arc(mid, b)
            halves = left + right
            ok = np.abs(whole - halves) <= _ARC_RTOL * halves
            ok |= ~(mid > a) | ~(b > mid)  # no room left to split
            if level == _ARC_MAX_LEVELS or sum(map(len, kept_a)) + 2 * len(a) > budget:
                ok[:] = True
            kept_a.append(a[ok])
            kept_b.append(b[ok])
            kept_arc.append(whole[ok])
            split = ~ok
            if not split.any():
                break
            a = np.concatenate([a[split], mid[split]])
            b = np.concatenate([mid[split], b[split]])
            whole = np.concatenate([left[split], right[split]])
        sub_a = np.concatenate(kept_a)
        order = np.argsort(sub_a, kind="stable")
        sub_a = sub_a[order]
        sub_b = np.concatenate(kept_b)[order]
        sub_arc = np.concatenate(kept_arc)[order]
        cumulative = np.concatenate([[0.0], np.cumsum(sub_arc)])
        self._sub_t = np.concatenate([sub_a, sub_b[-1:]])
        self._sub_arc = cumulative
        # the knots are among the interval ends; a piece split or not
        at_knot = np.searchsorted(self._sub_t, knots)
        self._knot_arc = cumulative[at_knot]
        self._split = np.diff(at_knot) > 1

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
        """Spline parameters at arc lengths ``arc`` (vectorised).

        On a piece that the arc-length table did not split, Newton's method from the linear
        guess (the previous release's iteration, kept so that accurate paths stay bit for
        bit the same); a sample it leaves with a residual above the tolerance, and every
        sample on a split piece, is solved again by a bracketed Newton iteration on its
        interval of the table (a Newton step that leaves the bracket is replaced by a
        bisection), which converges on every monotone arc length.
        """
        tol = _INVERT_RTOL * max(self.length, 1.0)
        piece = np.clip(
            np.searchsorted(self._knot_arc, arc, side="right") - 1, 0, len(self._knots) - 2
        )
        smooth = ~self._split[piece]
        if smooth.all():
            t, good = self._newton_on_pieces(arc, piece, tol)
        else:
            t = np.empty_like(arc)
            good = np.zeros(arc.shape, dtype=bool)
            t[smooth], good[smooth] = self._newton_on_pieces(arc[smooth], piece[smooth], tol)
        redo = ~good
        if redo.any():
            t[redo] = self._bracketed(arc[redo], tol)
        return t

    def _newton_on_pieces(
        self, arc: NDArray, piece: NDArray, tol: float
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """The previous release's Newton iteration per piece, and which samples converged."""
        t0, t1 = self._knots[piece], self._knots[piece + 1]
        s0, s1 = self._knot_arc[piece], self._knot_arc[piece + 1]
        t = t0 + (arc - s0) / (s1 - s0) * (t1 - t0)
        for _ in range(50):
            residual = s0 + self._arc(t0, t) - arc
            speed = np.linalg.norm(self._velocity(t), axis=-1)
            t = np.clip(t - residual / speed, t0, t1)
            if np.max(np.abs(residual), initial=0.0) < 1e-12 * max(self.length, 1.0):
                # converged before this last step, which can only have improved it
                return t, np.ones(arc.shape, dtype=bool)
        with np.errstate(all="ignore"):
            final = s0 + self._arc(t0, t) - arc
        return t, np.abs(final) <= tol

    def _bracketed(self, arc: NDArray, tol: float) -> NDArray[np.float64]:
        """Parameters at arc lengths ``arc`` by safeguarded Newton on the table's intervals."""
        n_sub = len(self._sub_t) - 1
        sub = np.clip(np.searchsorted(self._sub_arc, arc, side="right") - 1, 0, n_sub - 1)
        a, b = self._sub_t[sub], self._sub_t[sub + 1]
        s_a, s_b = self._sub_arc[sub], self._sub_arc[sub + 1]
        lo, hi = a.copy(), b.copy()
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.clip(a + (arc - s_a) / (s_b - s_a) * (b - a), a, b)
            t = np.where(np.isfinite(t), t, 0.5 * (a + b))
            for _ in range(200):
                residual = s_a + self._arc(a, t) - arc
                done = np.abs(residual) <= tol
                if done.all():
                    break
                lo = np.where(residual < 0, t, lo)
                hi = np.where(residual > 0, t, hi)
                speed = np.linalg.norm(self._velocity(t), axis=-1)
                step = t - residual / speed
                inside = np.isfinite(step) & (step > lo) & (step < hi)
                t = np.where(done, t, np.where(inside, step, 0.5 * (lo + hi)))
                if not np.any((hi > lo) & ~done):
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


#: The reference kinds plain data and scenario files can state, by ``type``.
REFERENCE_TYPES: dict[str, type] = {
    cls.KIND: cls for cls in (Lissajous, Circle, Lemniscate, Waypoints)
}


def _from_dict(cls: type, data: dict[str, Any]):
    check_instance("data", data, dict, "a dict")
    kind = data.get("type", cls.KIND)
    if kind != cls.KIND:
        raise ValueError(f"data['type'] must be {cls.KIND!r} for {cls.__name__}, got {kind!r}")
    return cls(**{k: v for k, v in data.items() if k != "type"})
