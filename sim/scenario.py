"""Scenarios: a reference, obstacles, the start, limits and noise, validated once.

:func:`course` is the task's standard scenario (its numbers: the task's ``SCENARIO.md``, not
part of this repository; pictured in ``docs/scenarios/``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sim.geometry import clearance
from sim.obstacles import MAX_MOVING_OBSTACLES, LinearPath, MovingObstacle
from sim.references import MAX_PERIOD, Lissajous, Waypoints
from sim.scenarios.toml_writer import write_toml
from sim.validation import (
    COORDINATE_LIMIT,
    MAGNITUDE_LIMIT,
    WrongTypeError,
    check_array,
    check_int,
    check_number,
    float_array,
)

__all__ = [
    "COORDINATE_LIMIT",
    "MAX_MOVING_OBSTACLES",
    "MAX_OBSTACLES",
    "MAX_PERIOD",
    "MAX_STEPS",
    "MAX_STEP_INDEX",
    "REFERENCE_HORIZON_ALLOWANCE",
    "Scenario",
    "check_reference_values",
    "check_scenario_fields",
    "course",
    "reference_table",
]


#: Steps beyond ``steps`` at which a non-periodic reference is checked on construction: a
#: receding-horizon controller asks for the reference up to its horizon past the last step,
#: and 64 steps covers every horizon in this toolkit (the CEC's default is 9).
REFERENCE_HORIZON_ALLOWANCE = 64


def _float_tuple(name: str, value, size: int) -> tuple[float, ...]:
    # + 0.0 turns a negative zero into 0.0 and leaves every other float bit for bit
    return tuple(float(v) + 0.0 for v in check_array(name, value, (size,)))


def _has_negative_zero(values) -> bool:
    arr = np.asarray(values, dtype=float)
    return bool(np.any((arr == 0.0) & np.signbit(arr)))


def check_scenario_fields(names, where: str) -> None:
    """Raise ``ValueError`` (also a ``TypeError``) naming the names in ``names`` that are
    not fields of :class:`Scenario`, ``where`` they were given, and the known fields."""
    known = [f.name for f in dataclasses.fields(Scenario)]
    unknown = sorted(set(names) - set(known))
    if unknown:
        raise WrongTypeError(f"unknown scenario field(s) {unknown} in {where}; known: {known}")


def _limited_tuple(name: str, value, size: int) -> tuple[float, ...]:
    """:func:`_float_tuple`, each entry within ±:data:`MAGNITUDE_LIMIT`."""
    out = _float_tuple(name, value, size)
    if max(map(abs, out)) > MAGNITUDE_LIMIT:
        raise ValueError(
            f"{name} must lie within +-MAGNITUDE_LIMIT = {MAGNITUDE_LIMIT:g} "
            f"(sim.validation.MAGNITUDE_LIMIT), got {value!r}"
        )
    return out


def _range(name: str, value) -> tuple[float, float]:
    lo, hi = _limited_tuple(name, value, 2)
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
        asked, length = getattr(reference, "speed", None), getattr(reference, "length", None)
        hint = ""
        if asked is not None and length is not None and float(asked) <= v_range[1]:
            # a closed sim.Waypoints lap rounded to the nearer whole number of steps
            most = float(length) / (math.ceil(float(length) / (v_range[1] * dt)) * dt)
            hint = (
                f" (speed {float(asked)!r} m/s was asked for: a closed path's lap is a whole "
                f"number of steps, driven at step_speed; a speed of at most {most:.6g} m/s "
                "keeps it within)"
            )
        raise ValueError(
            f"reference speed must be <= v_range[1] = {v_range[1]!r}, got {float(speed)!r} "
            f"m/s{hint}"
        )


def reference_table(reference, n: int, context: str = "") -> NDArray[np.float64]:
    """``reference(k)`` for the integer array k = 0 ... ``n`` − 1, checked (the one place a
    reference is evaluated and validated over many steps).

    Raises
    ------
    ValueError
        If the call fails, or its output fails :func:`check_reference_values`; the message
        ends with ``context`` (e.g. which scenario and why these steps).
    """
    k = np.arange(n)
    tail = f"; {context}" if context else ""
    try:
        values = reference(k)
    except Exception as exc:
        raise ValueError(
            f"reference(k) failed for the integer array k = 0..{n - 1}: "
            f"{type(exc).__name__}: {exc}{tail}"
        ) from exc
    try:
        return check_reference_values(values, k)
    except ValueError as exc:
        if not context:
            raise
        raise ValueError(f"{exc}{tail}") from None


def check_reference_values(values, steps, what: str = "reference") -> NDArray[np.float64]:
    """``values`` (what ``reference(steps)`` returned) as a finite (n, 3) float array.

    Raises
    ------
    ValueError
        Naming ``reference``, the first bad step and its value, if the output has the wrong
        shape, is not numeric, is not finite or has a position (x, y) beyond
        ±:data:`~sim.validation.COORDINATE_LIMIT`.
    """
    steps = np.asarray(steps)
    arr = float_array(values)
    if arr is None:
        raise WrongTypeError(
            f"{what}(k) must return numbers (x, y, theta), got {_short(values)} "
            f"for k = {steps.min()}..{steps.max()}"
        )
    if arr.shape != (len(steps), 3):
        raise ValueError(
            f"{what}(k) for an array k of {len(steps)} steps must return shape "
            f"({len(steps)}, 3), got shape {arr.shape}"
        )
    bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
    if bad.size:
        i = bad[0]
        raise ValueError(
            f"{what}(k) must be finite, got {arr[i].tolist()} at step k={int(steps[i])} "
            f"({bad.size} non-finite steps in {int(steps[0])}..{int(steps[-1])})"
        )
    far = np.flatnonzero(np.max(np.abs(arr[:, :2]), axis=1, initial=0.0) > COORDINATE_LIMIT)
    if far.size:
        i = far[0]
        raise ValueError(
            f"{what}(k) positions must lie within +-COORDINATE_LIMIT = {COORDINATE_LIMIT:g} m "
            f"(sim.validation.COORDINATE_LIMIT), got {arr[i].tolist()} at step k={int(steps[i])}"
        )
    return arr


def _last_axis(name: str, value, size: int) -> NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        message = f"{name} must be a float array of shape (..., {size}), got {value!r}"
        raise ValueError(message) from None
    if arr.shape[-1:] != (size,):
        raise ValueError(f"{name} must have shape (..., {size}), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {_short(np.asarray(value).tolist())}")
    return arr


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 120 else text[:120] + "..."


def _steps_of(k) -> NDArray[np.int64]:
    """``k`` as an integer array of step indices in [0, 2**62] (TypeError or ValueError
    naming it otherwise)."""
    k_arr = np.asarray(k)
    if k_arr.dtype.kind not in "iu" or isinstance(k, (bool, np.bool_)):
        raise TypeError(f"k must be an int or an integer array (step indices), got {k!r}")
    if k_arr.size and (k_arr.min() < 0 or k_arr.max() > MAX_STEP_INDEX):
        raise ValueError(f"k must be step indices in [0, 2**62], got {_short(k)}")
    return k_arr.astype(np.int64, copy=False)


#: Largest step index a controller, a reference's table or the obstacles are asked for:
#: k plus a horizon stays within numpy's int64.
MAX_STEP_INDEX = 2**62

#: Largest ``steps`` accepted: a run keeps all of its states, so a bound keeps a typo from
#: becoming a MemoryError (10^6 steps are 40 MB of states, controls and references). A
#: reference's period is bounded alike (:data:`MAX_PERIOD`, the same number).
MAX_STEPS = 1_000_000

#: Largest number of obstacles: a run computes the clearance of every state to every
#: obstacle, so 10^4 obstacles keep a run of 240 steps at 20 MB (checked before the
#: obstacles are converted).
MAX_OBSTACLES = 10_000


def _without_negative_zero(obstacle):
    """``obstacle`` itself, or (a sim.LinearPath whose start or velocity holds a negative
    zero) a copy with 0.0 there, so that the scenario stores no negative zero. The radius
    is > 0 and a sim.Waypoints path normalises its own points."""
    path = getattr(obstacle, "path", None)
    if not isinstance(obstacle, MovingObstacle) or not isinstance(path, LinearPath):
        return obstacle  # refused or kept as it is by the checks that follow
    if not _has_negative_zero([*path.start, *path.velocity]):
        return obstacle
    path = dataclasses.replace(
        path,
        start=tuple(v + 0.0 for v in path.start),
        velocity=tuple(v + 0.0 for v in path.velocity),
    )
    return dataclasses.replace(obstacle, path=path)


def _is_array_like(value) -> bool:
    try:
        np.asarray(value)
    except (TypeError, ValueError):
        return False
    return True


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
    name : str
        A label, for tables and file names.
    moving_obstacles : sequence of sim.MovingObstacle
        Discs whose centre moves along a known path (:mod:`sim.obstacles`); none by
        default. At step k the free space is the box minus the static discs and the
        moving discs where they are at k (:meth:`obstacles_at`).

    Every number is stored without a negative zero (``-0.0`` becomes ``0.0``, every other
    value bit for bit the same; sim's references and moving obstacles' paths store theirs
    alike), so that the fingerprint, a saved file and every consumer of a scenario built
    with ``-0.0`` agree with those of the one built with ``0.0``.

    Raises
    ------
    ValueError
        Naming the field and the value, for wrong shapes, non-numeric or non-finite numbers,
        radius <= 0, dt <= 0, negative noise, empty or reversed ranges, steps outside
        [1, :data:`MAX_STEPS`], more than :data:`MAX_OBSTACLES` obstacles, bounds or
        obstacles (centre or radius) beyond ±:data:`COORDINATE_LIMIT` (10^9 m, so that no
        distance overflows), a reference
        period above :data:`MAX_PERIOD`, x0 inside an obstacle or outside the bounds, or a
        reference that fails, has the wrong shape, is not finite or lies beyond the
        coordinate limit at some step a run can ask for: one
        period when ``reference.period`` is set, else ``steps`` + 1 +
        :data:`REFERENCE_HORIZON_ALLOWANCE` steps (the message names the step and value).
        For a moving obstacle (the message names ``moving_obstacles[i]``, the key and the
        value): more than :data:`MAX_MOVING_OBSTACLES`, a ``sim.Waypoints`` path whose
        ``dt`` is not the scenario's, a bouncing ``sim.LinearPath`` whose disc does not
        start inside the box, a centre that fails, is not finite or lies beyond
        ±:data:`COORDINATE_LIMIT` at a step k = 0 ... ``steps`` +
        :data:`REFERENCE_HORIZON_ALLOWANCE`, a centre outside the box at k = 0 (a disc may
        leave the box later: it then no longer matters), or a disc that holds x0 at k = 0.
    TypeError
        If ``name`` is not a str, ``moving_obstacles`` is not a list or tuple of
        :class:`sim.MovingObstacle`.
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
    moving_obstacles: tuple[MovingObstacle, ...] = ()

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a str, got {self.name!r}")
        if not callable(self.reference):
            raise WrongTypeError(f"reference must be callable, got {self.reference!r}")
        try:
            count = len(self.obstacles)
        except TypeError:
            count = None
        if count is not None and count > MAX_OBSTACLES:
            raise ValueError(
                f"obstacles must hold at most MAX_OBSTACLES = {MAX_OBSTACLES} rows "
                f"(sim.scenario.MAX_OBSTACLES), got {count}"
            )
        obstacles = np.asarray(self.obstacles) if _is_array_like(self.obstacles) else None
        if obstacles is not None and obstacles.shape in ((0,), (0, 3)):
            obstacles = np.zeros((0, 3))  # no obstacles: [] or an empty (0, 3) array
        else:
            obstacles = check_array(
                "obstacles", self.obstacles, (None, 3), what="of rows (x, y, radius)"
            )
        if np.any(obstacles[:, 2] <= 0):
            raise ValueError(f"obstacles radius must be > 0, got radii {obstacles[:, 2].tolist()}")
        far = np.flatnonzero(np.max(np.abs(obstacles), axis=1, initial=0.0) > COORDINATE_LIMIT)
        if far.size:
            raise ValueError(
                f"obstacles (x, y, radius) must lie within +-COORDINATE_LIMIT = "
                f"{COORDINATE_LIMIT:g} m (sim.validation.COORDINATE_LIMIT), got obstacles"
                f"[{far[0]}] = {obstacles[far[0]].tolist()}"
            )
        obstacles = obstacles + 0.0  # no negative zero (a copy: the caller's array untouched)
        obstacles.setflags(write=False)
        set_(self, "obstacles", obstacles)

        dt = check_number("dt", self.dt, 0.0, low_open=True, limit=MAGNITUDE_LIMIT)
        set_(self, "dt", dt + 0.0)
        set_(self, "steps", check_int("steps", self.steps, 1, MAX_STEPS))

        noise_std = _limited_tuple("noise_std", self.noise_std, 3)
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
        if max(map(abs, bounds)) > COORDINATE_LIMIT:
            raise ValueError(
                f"bounds must lie within +-COORDINATE_LIMIT = {COORDINATE_LIMIT:g} m "
                f"(sim.validation.COORDINATE_LIMIT), got {bounds!r}"
            )
        set_(self, "bounds", bounds)

        x0 = np.array(_float_tuple("x0", self.x0, 3))
        x0.setflags(write=False)
        set_(self, "x0", x0)
        if not self.in_bounds(x0[:2]):
            raise ValueError(f"x0 must lie inside bounds {bounds}, got x0={x0.tolist()}")
        if self._in_static_obstacle(x0[:2]):
            raise ValueError(f"x0 must lie outside the obstacles, got x0={x0.tolist()}")
        self._check_reference()
        self._check_moving_obstacles()

    def _check_moving_obstacles(self) -> None:
        """Validate the moving obstacles over every step a run can ask for (see Raises)."""
        moving = self.moving_obstacles
        if not isinstance(moving, (list, tuple)):
            raise TypeError(
                "moving_obstacles must be a list or tuple of sim.MovingObstacle, got "
                f"{type(moving).__name__} {_short(moving)}"
            )
        if len(moving) > MAX_MOVING_OBSTACLES:
            raise ValueError(
                f"moving_obstacles must hold at most MAX_MOVING_OBSTACLES = "
                f"{MAX_MOVING_OBSTACLES} (sim.obstacles.MAX_MOVING_OBSTACLES), got {len(moving)}"
            )
        object.__setattr__(self, "moving_obstacles", tuple(map(_without_negative_zero, moving)))
        n = self.steps + 1 + REFERENCE_HORIZON_ALLOWANCE
        k = np.arange(n)
        xmin, xmax, ymin, ymax = self.bounds
        for i, obstacle in enumerate(self.moving_obstacles):
            name = f"moving_obstacles[{i}]"
            if not isinstance(obstacle, MovingObstacle):
                raise TypeError(
                    f"{name} must be a sim.MovingObstacle, got {type(obstacle).__name__} "
                    f"{_short(obstacle)}"
                )
            path, r = obstacle.path, obstacle.radius
            if isinstance(path, Waypoints) and not math.isclose(path.dt, self.dt, rel_tol=1e-12):
                raise ValueError(
                    f"{name}.path.dt must equal the scenario's dt {self.dt!r}, got {path.dt!r}"
                )
            if isinstance(path, LinearPath) and path.bounce:
                sx, sy = path.start
                if not (xmin + r <= sx <= xmax - r and ymin + r <= sy <= ymax - r):
                    raise ValueError(
                        f"{name}.path.start must keep a bouncing disc of radius {r!r} inside "
                        f"bounds {self.bounds}, got start {list(path.start)}"
                    )
            try:
                centres = obstacle.centres(k, self.dt, self.bounds)
                first = obstacle.centres(np.int64(0), self.dt, self.bounds)
            except Exception as exc:
                raise ValueError(
                    f"{name}.path(k) failed for k = 0..{n - 1}: {type(exc).__name__}: {exc}"
                ) from exc
            bad = np.flatnonzero(~np.all(np.isfinite(centres), axis=1))
            if bad.size:
                j = int(bad[0])
                raise ValueError(
                    f"{name}.path centre must be finite, got {centres[j].tolist()} at step "
                    f"k={j} ({bad.size} non-finite steps in 0..{n - 1})"
                )
            far = np.flatnonzero(np.max(np.abs(centres), axis=1) > COORDINATE_LIMIT)
            if far.size:
                j = int(far[0])
                raise ValueError(
                    f"{name}.path centre must lie within +-COORDINATE_LIMIT = "
                    f"{COORDINATE_LIMIT:g} m, got {centres[j].tolist()} at step k={j}"
                )
            cx, cy = centres[0]
            if not (xmin <= cx <= xmax and ymin <= cy <= ymax):
                raise ValueError(
                    f"{name}.path centre must lie inside bounds {self.bounds} at k=0, got "
                    f"{centres[0].tolist()}"
                )
            if not np.allclose(first, centres[0], rtol=1e-9, atol=1e-9):
                raise ValueError(
                    f"{name}.path(0) = {first.tolist()} differs from path(np.arange(n))[0] = "
                    f"{centres[0].tolist()}"
                )
            gap = float(np.hypot(*(self.x0[:2] - centres[0])))
            if not gap > r:
                raise ValueError(
                    f"{name} must start clear of x0: its centre at k=0 {centres[0].tolist()} "
                    f"with radius {r!r} is {gap:.6g} m from x0 = {self.x0[:2].tolist()}"
                )

    def _check_reference(self) -> None:
        """Evaluate the reference over every step a run can ask for, and check it."""
        period = getattr(self.reference, "period", None)
        if period is not None:
            check_int("reference.period", period, 1)
            if period > MAX_PERIOD:
                raise ValueError(
                    f"reference.period must be <= MAX_PERIOD = {MAX_PERIOD} "
                    f"(sim.references.MAX_PERIOD), got {period!r}"
                )
            n = int(period)
        else:
            n = self.steps + 1 + REFERENCE_HORIZON_ALLOWANCE
        _check_reference_speed(self.reference, self.dt, self.v_range)
        table = reference_table(self.reference, n)
        try:
            first = np.asarray(self.reference(np.int64(0)), dtype=float)
        except Exception as exc:
            raise ValueError(
                f"reference(k) failed for the int k = 0: {type(exc).__name__}: {exc}"
            ) from exc
        if first.shape != (3,):
            raise ValueError(f"reference(k) for an int k must return shape (3,), got {first.shape}")
        if not np.allclose(first, table[0], rtol=1e-9, atol=1e-9, equal_nan=False):
            raise ValueError(
                f"reference(0) = {first.tolist()} differs from reference(np.arange(n))[0] = "
                f"{table[0].tolist()}"
            )

    @property
    def period(self) -> int | None:
        """The reference's period in steps, or None if it is not periodic."""
        period = getattr(self.reference, "period", None)
        return None if period is None else int(period)

    def references(self, k) -> NDArray[np.float64]:
        """Reference states at step(s) ``k`` (an int or an integer array), shape (..., 3)."""
        k_arr = np.asarray(k)
        if k_arr.dtype.kind not in "iu":
            raise TypeError(f"k must be an int or an integer array, got {k!r}")
        return np.asarray(self.reference(k_arr.astype(np.int64, copy=False)), dtype=float)

    def obstacles_at(self, k) -> NDArray[np.float64]:
        """Every disc (x, y, radius) at step(s) ``k``: shape ``np.shape(k) + (n, 3)``.

        The static ``obstacles`` first, then the moving obstacles where they are at step k
        (in the order of ``moving_obstacles``): the rows the CEC and every time-indexed
        clearance use. Vectorised over k (a loop over the moving obstacles only).

        Raises
        ------
        TypeError
            If ``k`` is not an int or an integer array.
        ValueError
            If ``k`` holds a step outside [0, 2**62], or a moving obstacle's callable path
            fails or is not finite at one (beyond the steps the scenario validated; the
            message names ``moving_obstacles[j]`` and the step).
        """
        k_arr = _steps_of(k)
        static = np.broadcast_to(self.obstacles, k_arr.shape + self.obstacles.shape)
        if not self.moving_obstacles:
            return static
        moving = np.empty((*k_arr.shape, len(self.moving_obstacles), 3))
        for j, obstacle in enumerate(self.moving_obstacles):
            try:
                moving[..., j, :2] = obstacle.centres(k_arr, self.dt, self.bounds)
            except ValueError as exc:  # a callable path not finite beyond the validated steps
                raise type(exc)(f"moving_obstacles[{j}]: {exc}") from exc
            moving[..., j, 2] = obstacle.radius
        return np.concatenate([static, moving], axis=-2)

    def _at(self, p, k, what: str) -> tuple[NDArray[np.float64], NDArray | None]:
        """``p`` checked, and the discs at ``k`` (None: the static ones serve)."""
        p = _last_axis("p", p, 2)
        if k is None:
            if self.moving_obstacles:
                raise ValueError(
                    f"k (the step index) must be given to {what} of scenario {self.name!r}, "
                    f"which has {len(self.moving_obstacles)} moving obstacles; got k=None"
                )
            return p, None
        if not self.moving_obstacles:
            _steps_of(k)
            return p, None
        return p, self.obstacles_at(k)

    def clearance(self, p, k=None) -> NDArray[np.float64]:
        """Signed distance of positions ``p`` (..., 2) to the edge of the free space.

        Positive inside the free space, negative inside an obstacle or outside the box.

        Parameters
        ----------
        p : array_like, shape (..., 2)
            Positions in metres.
        k : int or integer array, optional
            The step of each position (broadcast against ``p``'s leading axes): the moving
            obstacles are taken where they are then. Required when the scenario has moving
            obstacles; without them it changes nothing (the result is broadcast to it).
        """
        p, discs = self._at(p, k, "clearance")
        if discs is not None:
            return clearance(p, self.bounds, discs)
        out = clearance(p, self.bounds, self.obstacles)
        if k is None:
            return out
        return np.broadcast_to(out, np.broadcast_shapes(out.shape, np.shape(k)))

    def in_bounds(self, p) -> NDArray[np.bool_]:
        """Whether positions ``p`` (..., 2) lie inside the box (edges included)."""
        p = _last_axis("p", p, 2)
        xmin, xmax, ymin, ymax = self.bounds
        return (p[..., 0] >= xmin) & (p[..., 0] <= xmax) & (p[..., 1] >= ymin) & (p[..., 1] <= ymax)

    def in_obstacle(self, p, k=None) -> NDArray[np.bool_]:
        """Whether positions ``p`` (..., 2) lie inside an obstacle (edges included).

        ``k``: the step of each position, as for :meth:`clearance` (required with moving
        obstacles).
        """
        p, discs = self._at(p, k, "in_obstacle")
        if discs is not None:
            d = np.linalg.norm(p[..., None, :] - discs[..., :2], axis=-1)
            return np.any(d <= discs[..., 2], axis=-1)
        out = self._in_static_obstacle(p)
        if k is None:
            return out
        return np.broadcast_to(out, np.broadcast_shapes(out.shape, np.shape(k)))

    def _in_static_obstacle(self, p: NDArray[np.float64]) -> NDArray[np.bool_]:
        if len(self.obstacles) == 0:
            return np.zeros(p.shape[:-1], dtype=bool)
        d = np.linalg.norm(p[..., None, :] - self.obstacles[:, :2], axis=-1)
        return np.any(d <= self.obstacles[:, 2], axis=-1)

    def in_collision(self, p, k=None) -> NDArray[np.bool_]:
        """Whether positions ``p`` (..., 2) are outside the free space (at step(s) ``k``,
        required with moving obstacles, as for :meth:`clearance`)."""
        return ~self.in_bounds(p) | self.in_obstacle(p, k)

    def clip_control(self, u) -> NDArray[np.float64]:
        """Clip controls (..., 2) to ``v_range`` x ``w_range``."""
        lo = np.array([self.v_range[0], self.w_range[0]])
        hi = np.array([self.v_range[1], self.w_range[1]])
        return np.clip(_last_axis("u", u, 2), lo, hi)

    def fingerprint(self) -> str:
        """A hex digest of every number that defines the scenario.

        The reference enters through its values over one period (or over ``steps + 1``
        steps when it is not periodic), so two scenarios with equal fingerprints pose the
        same problem. Moving obstacles enter through their radius and their centres at
        every validated step (a scenario without them keeps the fingerprint it had).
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
        for obstacle in self.moving_obstacles:  # none: the static fingerprint is unchanged
            k = np.arange(self.steps + 1 + REFERENCE_HORIZON_ALLOWANCE)  # what was validated
            centres = obstacle.centres(k, self.dt, self.bounds)
            parts += [np.array([obstacle.radius]), np.round(centres, 12)]
        digest = hashlib.sha256()
        for part in parts:
            digest.update(np.ascontiguousarray(part, dtype=np.float64).tobytes())
        return digest.hexdigest()[:16]

    def save(self, path) -> Path:
        """Write this scenario as a TOML scenario file (see :mod:`sim.scenarios.files`).

        :func:`sim.load_scenario` reads it back exactly. Raises ``ValueError`` if the
        reference is not a sim.Lissajous, sim.Circle, sim.Lemniscate or sim.Waypoints, or
        if ``path`` cannot be written (the message names the file); ``TypeError`` if
        ``path`` is not a str or a path-like object.
        """
        return write_toml(self, path)

    def replace(self, **changes) -> Scenario:
        """A copy with some fields changed (validated again).

        Raises
        ------
        ValueError
            For a name that is not a field (also a ``TypeError``; the message names it and
            lists the known fields), or a bad value (see :class:`Scenario`).
        """
        check_scenario_fields(changes, "the changes to Scenario.replace")
        return dataclasses.replace(self, **changes)


def course() -> Scenario:
    """The task's standard scenario, exactly as its ``SCENARIO.md`` gives it.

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
