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

__all__ = ["Circle", "Lemniscate", "Lissajous", "PeriodicReference"]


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
