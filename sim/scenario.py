"""Scenarios: a reference, obstacles, the start, limits and noise, validated once.

:func:`course` is the seed document's standard scenario (see ``shared/SCENARIO.md``).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sim.references import Lissajous

__all__ = ["Scenario", "course"]


def _float_tuple(name: str, value, size: int) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {size} numbers, got {value!r}") from None
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got shape {arr.shape}: {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return tuple(float(v) for v in arr)


def _range(name: str, value) -> tuple[float, float]:
    lo, hi = _float_tuple(name, value, 2)
    if not lo < hi:
        raise ValueError(f"{name} must be (low, high) with low < high, got {value!r}")
    return lo, hi


def _check_reference_speed(reference, dt: float, v_range: tuple[float, float]) -> None:
    """A reference declaring ``max_speed`` (e.g. sim.Waypoints) must be drivable."""
    speed = getattr(reference, "max_speed", None)
    if speed is None:
        return
    ref_dt = getattr(reference, "dt", None)
    if ref_dt is not None and not math.isclose(float(ref_dt), dt, rel_tol=1e-12):
        raise ValueError(
            f"reference dt must equal the scenario's dt {dt!r}, got reference dt {ref_dt!r}"
        )
    if float(speed) > v_range[1] * (1.0 + 1e-12):
        raise ValueError(
            f"reference speed must be <= v_range[1] = {v_range[1]!r}, got {float(speed)!r} m/s"
        )


@dataclass(frozen=True, eq=False)
class Scenario:
    """A tracking problem: follow ``reference`` from ``x0`` without leaving the free space.

    The free space is the box ``bounds`` = (xmin, xmax, ymin, ymax) minus the closed
    discs ``obstacles`` (rows x, y, radius). Motion noise is additive Gaussian with
    per-coordinate standard deviations ``noise_std`` (not variances).

    Parameters
    ----------
    reference : callable
        ``reference(k)`` for an int or integer array ``k`` returns (3,) or (n, 3) floats
        (x, y, theta); it should carry ``period`` (int steps or None).
    obstacles : array_like, shape (n, 3)
        Circles (x, y, radius), radius > 0. ``n`` may be 0.
    x0 : array_like, shape (3,)
        Initial state, in the free space.
    dt : float
        Time step in seconds.
    steps : int
        Number of control steps in one run.
    noise_std : (3,) floats >= 0
        Standard deviations of the motion noise on (x, y, theta).
    v_range, w_range : (low, high)
        Limits on linear and angular velocity.
    bounds : (xmin, xmax, ymin, ymax)
        The box the robot must stay in.

    Raises
    ------
    ValueError
        Naming the field and the value, for wrong shapes, non-finite numbers, radius <= 0,
        dt <= 0, negative noise, empty or reversed ranges, steps < 1, or x0 inside an
        obstacle or outside the bounds.
    """

    reference: Callable
    obstacles: NDArray[np.float64]
    x0: NDArray[np.float64]
    dt: float = 0.5
    steps: int = 240
    noise_std: tuple[float, float, float] = (0.04, 0.04, 0.004)
    v_range: tuple[float, float] = (0.0, 1.0)
    w_range: tuple[float, float] = (-1.0, 1.0)
    bounds: tuple[float, float, float, float] = (-3.0, 3.0, -3.0, 3.0)
    name: str = field(default="custom")

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not callable(self.reference):
            raise ValueError(f"reference must be callable, got {self.reference!r}")
        try:
            obstacles = np.array(self.obstacles, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(
                f"obstacles must be an (n, 3) array of (x, y, radius), got {self.obstacles!r}"
            ) from None
        if obstacles.size == 0:
            obstacles = np.zeros((0, 3))
        elif obstacles.ndim != 2 or obstacles.shape[1] != 3:
            raise ValueError(
                f"obstacles must have shape (n, 3) of (x, y, radius), got shape {obstacles.shape}"
            )
        if not np.all(np.isfinite(obstacles)):
            raise ValueError(f"obstacles must be finite, got {obstacles.tolist()}")
        if np.any(obstacles[:, 2] <= 0):
            raise ValueError(f"obstacles radius must be > 0, got radii {obstacles[:, 2].tolist()}")
        obstacles.setflags(write=False)
        set_(self, "obstacles", obstacles)

        dt = float(self.dt)
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite number > 0, got {self.dt!r}")
        set_(self, "dt", dt)
        if isinstance(self.steps, bool) or not isinstance(self.steps, (int, np.integer)):
            raise ValueError(f"steps must be an int >= 1, got {self.steps!r}")
        if self.steps < 1:
            raise ValueError(f"steps must be an int >= 1, got {self.steps!r}")
        set_(self, "steps", int(self.steps))

        noise_std = _float_tuple("noise_std", self.noise_std, 3)
        if min(noise_std) < 0:
            raise ValueError(f"noise_std must be >= 0 (standard deviations), got {noise_std!r}")
        set_(self, "noise_std", noise_std)
        set_(self, "v_range", _range("v_range", self.v_range))
        set_(self, "w_range", _range("w_range", self.w_range))
        bounds = _float_tuple("bounds", self.bounds, 4)
        if not (bounds[0] < bounds[1] and bounds[2] < bounds[3]):
            raise ValueError(
                f"bounds must be (xmin, xmax, ymin, ymax) with xmin < xmax and ymin < ymax, "
                f"got {bounds!r}"
            )
        set_(self, "bounds", bounds)

        x0 = np.array(_float_tuple("x0", self.x0, 3))
        x0.setflags(write=False)
        set_(self, "x0", x0)
        if not self.in_bounds(x0[:2]):
            raise ValueError(f"x0 must lie inside bounds {bounds}, got x0={x0.tolist()}")
        if self.in_obstacle(x0[:2]):
            raise ValueError(f"x0 must lie outside the obstacles, got x0={x0.tolist()}")

        period = getattr(self.reference, "period", None)
        if period is not None and (isinstance(period, bool) or int(period) != period or period < 1):
            raise ValueError(f"reference.period must be an int >= 1 or None, got {period!r}")
        _check_reference_speed(self.reference, self.dt, self.v_range)
        probe = np.asarray(self.reference(np.arange(2)), dtype=float)
        if probe.shape != (2, 3):
            raise ValueError(
                f"reference(np.arange(2)) must return shape (2, 3), got shape {probe.shape}"
            )

    @property
    def period(self) -> int | None:
        """The reference's period in steps, or None if it is not periodic."""
        period = getattr(self.reference, "period", None)
        return None if period is None else int(period)

    def references(self, k) -> NDArray[np.float64]:
        """Reference states at step(s) ``k`` as floats, shape (..., 3)."""
        return np.asarray(self.reference(np.asarray(k, dtype=np.int64)), dtype=float)

    def clearance(self, p) -> NDArray[np.float64]:
        """Signed distance of positions ``p`` (..., 2) to the edge of the free space.

        Positive inside the free space, negative inside an obstacle or outside the box.
        """
        p = np.asarray(p, dtype=float)
        xmin, xmax, ymin, ymax = self.bounds
        box = np.minimum.reduce(
            [p[..., 0] - xmin, xmax - p[..., 0], p[..., 1] - ymin, ymax - p[..., 1]]
        )
        if len(self.obstacles) == 0:
            return box
        centers, radii = self.obstacles[:, :2], self.obstacles[:, 2]
        dist = np.linalg.norm(p[..., None, :] - centers, axis=-1) - radii
        return np.minimum(box, dist.min(axis=-1))

    def in_bounds(self, p) -> NDArray[np.bool_]:
        """Whether positions ``p`` (..., 2) lie inside the box (edges included)."""
        p = np.asarray(p, dtype=float)
        xmin, xmax, ymin, ymax = self.bounds
        return (p[..., 0] >= xmin) & (p[..., 0] <= xmax) & (p[..., 1] >= ymin) & (p[..., 1] <= ymax)

    def in_obstacle(self, p) -> NDArray[np.bool_]:
        """Whether positions ``p`` (..., 2) lie inside an obstacle (edges included)."""
        p = np.asarray(p, dtype=float)
        if len(self.obstacles) == 0:
            return np.zeros(p.shape[:-1], dtype=bool)
        d = np.linalg.norm(p[..., None, :] - self.obstacles[:, :2], axis=-1)
        return np.any(d <= self.obstacles[:, 2], axis=-1)

    def in_collision(self, p) -> NDArray[np.bool_]:
        """Whether positions ``p`` (..., 2) are outside the free space."""
        return ~self.in_bounds(p) | self.in_obstacle(p)

    def clip_control(self, u) -> NDArray[np.float64]:
        """Clip controls (..., 2) to ``v_range`` x ``w_range``."""
        lo = np.array([self.v_range[0], self.w_range[0]])
        hi = np.array([self.v_range[1], self.w_range[1]])
        return np.clip(u, lo, hi)

    def fingerprint(self) -> str:
        """A hex digest of every number that defines the scenario.

        The reference enters through its values over one period (or over ``steps + 1``
        steps when it is not periodic), so two scenarios with equal fingerprints pose the
        same problem.
        """
        n = self.period if self.period is not None else self.steps + 1
        parts = [
            self.obstacles,
            self.x0,
            np.array([self.dt, self.steps, *self.noise_std, *self.v_range, *self.w_range]),
            np.array(self.bounds),
            np.array([-1 if self.period is None else self.period], dtype=float),
            np.round(self.references(np.arange(n)), 12),
        ]
        digest = hashlib.sha256()
        for part in parts:
            digest.update(np.ascontiguousarray(part, dtype=np.float64).tobytes())
        return digest.hexdigest()[:16]

    def save(self, path) -> Path:
        """Write this scenario as a TOML scenario file (see :mod:`sim.scenario_file`).

        :func:`sim.load_scenario` reads it back exactly. Raises ``ValueError`` if the
        reference is not a sim.Lissajous, sim.Circle, sim.Lemniscate or sim.Waypoints.
        """
        from sim.scenario_file import save_scenario

        return save_scenario(self, path)

    def replace(self, **changes) -> Scenario:
        """A copy with some fields changed (validated again)."""
        from dataclasses import replace

        return replace(self, **changes)


def course() -> Scenario:
    """The seed document's standard scenario, exactly as in ``shared/SCENARIO.md``.

    Lissajous reference (period 100 steps), dt 0.5 s, 240 steps, x0 = (1.5, 0, pi/2),
    v in [0, 1], omega in [-1, 1], noise std (0.04, 0.04, 0.004), obstacles
    (-2, -2, 0.5) and (1, 2, 0.5), free space [-3, 3]^2 minus the obstacles.
    """
    return Scenario(
        reference=Lissajous(),
        obstacles=np.array([[-2.0, -2.0, 0.5], [1.0, 2.0, 0.5]]),
        x0=np.array([1.5, 0.0, np.pi / 2]),
        dt=0.5,
        steps=240,
        noise_std=(0.04, 0.04, 0.004),
        v_range=(0.0, 1.0),
        w_range=(-1.0, 1.0),
        bounds=(-3.0, 3.0, -3.0, 3.0),
        name="course",
    )
