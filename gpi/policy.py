"""The solved policy: a controller on continuous states, saved and loaded as .npz.

On a continuous state the policy looks ahead on the interpolated value function. With
``horizon=1`` each candidate control (a product set, by default finer than the MDP's
control grid) is scored by ``u' R u + gamma E[V_{t+1}(e')]``, the expectation over the
position noise by ``quadrature`` Gauss-Hermite points per axis (1: the mean only). With
``horizon=2`` the ``prune`` best one-step candidates are scored again by a two-step
lookahead ``u0' R u0 + gamma [l(e1) + min_u1 (u1' R u1 + gamma E[V_{t+2}(e2)])]`` over the
MDP's control grid for ``u1``, with the stage cost ``l`` evaluated exactly at the
continuous predicted error. Candidates whose predicted position has clearance below
``safety_margin`` are rejected; if every candidate is, the robot escapes: the sequence
of :func:`sim.safety.escape.escape_sequences` (turn away, then drive off) that keeps the most
room after the noise of the next ``ESCAPE_STEPS`` steps is started (of the turns in place,
which tie, the one towards the open side: :func:`sim.safety.escape.best_escape`).
``lookahead=False`` gives the plain nearest-node lookup of the greedy grid policy.

A policy file binds its arrays to its metadata: the meta records each array's shape, dtype
and SHA-256, and a checksum over the canonical meta JSON; :meth:`Policy.load` verifies all
of them and names what does not match.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.polynomial.hermite_e import hermegauss
from numpy.typing import NDArray

from gpi.exceptions import PolicyFileError, ScenarioMismatchError
from gpi.fingerprint import mdp_fingerprint
from gpi.grid import Grid
from gpi.mdp import Parameters, collision_penalty
from gpi.result import SolveResult
from sim.cache import open_archive, write_atomic
from sim.lab.evaluate import jsonable
from sim.model import step, wrap_angle
from sim.safety import escape
from sim.safety.escape import away_heading, best_escape, escape_margins, escape_sequences
from sim.safety.fallback import Fallback
from sim.scenario import Scenario
from sim.simulate import check_state, check_step
from sim.validation import check_instance, check_int, check_number

__all__ = [
    "DEFAULT_CANDIDATES",
    "DEFAULT_HORIZON",
    "DEFAULT_PRUNE",
    "DEFAULT_QUADRATURE",
    "ESCAPE_BACKOFF",
    "ESCAPE_STEPS",
    "FORMAT_VERSION",
    "MAX_CANDIDATES",
    "Policy",
    "interpolate",
    "policy_path",
]

#: Version of the .npz policy file layout; files of another version are refused.
FORMAT_VERSION = 2
#: Speeds x turn rates of the lookahead's candidate controls (spread over the limits).
DEFAULT_CANDIDATES = (11, 21)
#: The most candidate controls (speeds x turn rates) a policy's lookahead may score: every
#: call steps, checks and interpolates each of them (with ``quadrature`` q at q² noise
#: points), so 10,000 keeps a call's arrays within tens of MB (the default is 231).
MAX_CANDIDATES = 10_000
#: Gauss-Hermite points per position axis of the noise expectation at the last step.
DEFAULT_QUADRATURE = 1
#: Steps of the lookahead (1 or 2).
DEFAULT_HORIZON = 2
#: One-step candidates re-scored by the two-step lookahead.
DEFAULT_PRUNE = 12
#: Steps and back-off (noise deviations per √step) of the escape taken when no candidate
#: keeps the margin: :mod:`sim.safety.escape`'s defaults, which ``mpc.CEC`` uses too.
ESCAPE_STEPS = escape.DEFAULT_STEPS
ESCAPE_BACKOFF = escape.DEFAULT_BACKOFF
#: The options a policy file stores and :meth:`Policy.load` accepts as overrides.
OPTIONS = ("lookahead", "candidates", "safety_margin", "quadrature", "horizon", "prune")

_ARRAYS = ("values", "actions")
_VALUES_DTYPE = np.dtype(np.float32)


class _Interpolator:
    """Multilinear interpolation on the grid's axes, as one gather of the 8 cell corners.

    Works on a slice padded with its first heading row appended (shape
    ``(n_theta + 1, n_x, n_y)``, flattened), so that the periodic heading needs no modulo.
    """

    def __init__(self, grid: Grid) -> None:
        self.x_nodes, self.y_nodes = grid.x_nodes, grid.y_nodes
        self.theta_ext = np.append(grid.theta_nodes, grid.theta_nodes[0] + 2.0 * np.pi)
        self.inv_dx = 1.0 / np.diff(self.x_nodes)
        self.inv_dy = 1.0 / np.diff(self.y_nodes)
        self.inv_dth = 1.0 / np.diff(self.theta_ext)
        self.n_x, self.n_y, self.n_theta = grid.n_x, grid.n_y, grid.n_theta
        xy = self.n_x * self.n_y
        self.corners = np.array(
            [0, 1, self.n_y, self.n_y + 1, xy, xy + 1, xy + self.n_y, xy + self.n_y + 1]
        )

    @staticmethod
    def pad(values: NDArray) -> NDArray:
        """Slices ``(..., n_theta, n_x, n_y)`` with the first heading row appended, flattened."""
        padded = np.concatenate([values, values[..., :1, :, :]], axis=-3)
        return padded.reshape(*values.shape[:-3], -1)

    @staticmethod
    def _cell(nodes, inv, x, last):
        i = np.searchsorted(nodes, x, side="right") - 1
        np.clip(i, 0, last, out=i)
        f = (x - nodes[i]) * inv[i]
        np.clip(f, 0.0, 1.0, out=f)
        return i, f

    def __call__(self, padded: NDArray, error: NDArray) -> NDArray[np.float64]:
        error = np.asarray(error, dtype=float)
        shape = error.shape[:-1]
        e = error.reshape(-1, 3)
        i, fx = self._cell(self.x_nodes, self.inv_dx, e[:, 0], self.n_x - 2)
        j, fy = self._cell(self.y_nodes, self.inv_dy, e[:, 1], self.n_y - 2)
        th = self.theta_ext[0] + np.mod(e[:, 2] - self.theta_ext[0], 2.0 * np.pi)
        k, fth = self._cell(self.theta_ext, self.inv_dth, th, self.n_theta - 1)
        base = (k * self.n_x + i) * self.n_y + j
        v = padded[base + self.corners[:, None]]  # (8, m)
        gx, gy = 1.0 - fx, 1.0 - fy
        low = gx * (gy * v[0] + fy * v[1]) + fx * (gy * v[2] + fy * v[3])
        high = gx * (gy * v[4] + fy * v[5]) + fx * (gy * v[6] + fy * v[7])
        return ((1.0 - fth) * low + fth * high).reshape(shape)


def interpolate(values: NDArray, grid: Grid, error: NDArray[np.float64]) -> NDArray[np.float64]:
    """Multilinear interpolation of one slice's values at continuous errors.

    Parameters
    ----------
    values : ndarray, shape (n_theta, n_x, n_y)
        One time slice of the value function.
    grid : Grid
    error : ndarray, shape (..., 3)
        Errors ``(ex, ey, eth)``; positions beyond the grid are clamped to its edge (as the
        MDP's transitions do), the heading wraps.

    Returns
    -------
    ndarray, shape (...)
        The interpolated values (exact at the nodes).
    """
    values = np.asarray(values)
    if values.shape != grid.slice_shape:
        raise ValueError(f"values must have shape {grid.slice_shape}, got {values.shape}")
    return _Interpolator(grid)(_Interpolator.pad(values.astype(float)), error)


def _control_product(n_v: int, n_w: int, scenario: Scenario) -> NDArray[np.float64]:
    v = np.linspace(*scenario.v_range, n_v)
    w = np.linspace(*scenario.w_range, n_w)
    gv, gw = np.meshgrid(v, w, indexing="ij")
    return np.stack([gv.ravel(), gw.ravel()], axis=-1)


def _quadratic_form(matrix: tuple, u: NDArray) -> NDArray[np.float64]:
    return np.einsum("...i,ij,...j->...", u, np.array(matrix), u)


def _check_options(options: dict[str, Any]) -> dict[str, Any]:
    """Validated lookahead options (a TypeError/ValueError names the bad one)."""
    out = {}
    for name, value in options.items():
        if name == "lookahead":
            if not isinstance(value, (bool, np.bool_)):
                raise TypeError(f"lookahead must be a bool, got {value!r}")
            out[name] = bool(value)
        elif name == "candidates":
            if (
                not isinstance(value, (tuple, list))
                or len(value) != 2
                or any(isinstance(c, bool) or not isinstance(c, (int, np.integer)) for c in value)
                or min(value) < 2
            ):
                raise ValueError(f"candidates must be two ints >= 2, got {value!r}")
            n_v, n_w = int(value[0]), int(value[1])
            if n_v * n_w > MAX_CANDIDATES:
                raise ValueError(
                    f"candidates must be two ints >= 2 whose product is at most "
                    f"MAX_CANDIDATES = {MAX_CANDIDATES:,} (gpi.policy.MAX_CANDIDATES), got "
                    f"{value!r}: {n_v * n_w:,} candidate controls"
                )
            out[name] = (n_v, n_w)
        elif name == "safety_margin":
            if value is not None:
                value = check_number("safety_margin", value, 0.0)
            out[name] = value
        elif name == "quadrature":
            out[name] = check_int("quadrature", value, 1)
            if out[name] > 9:
                raise ValueError(f"quadrature must be an int in [1, 9], got {value!r}")
        elif name == "horizon":
            if isinstance(value, bool) or value not in (1, 2):
                raise ValueError(f"horizon must be 1 or 2, got {value!r}")
            out[name] = int(value)
        elif name == "prune":
            out[name] = check_int("prune", value, 1)
        else:
            raise TypeError(f"unexpected keyword argument {name!r}; the options are {OPTIONS}")
    return out


def policy_path(path: str | os.PathLike) -> Path:
    """The file a policy given as ``path`` is saved to and read from.

    The one rule of :meth:`Policy.save`, :meth:`Policy.load` and
    :func:`gpi.solve_cached` (``path=``), also :func:`gpi.cache.policy_path`: ``path``
    itself if its name ends in ``.npz`` (lower case), else ``path`` with ``.npz`` appended
    (``"x"`` is ``x.npz``, ``"x.txt"`` is ``x.txt.npz``, ``"x.NPZ"`` is ``x.NPZ.npz``,
    ``"c.d.e"`` is ``c.d.e.npz``), so that ``load(p)`` reads what ``save(p)`` wrote.

    Raises
    ------
    TypeError
        If ``path`` is not a non-empty str or path-like object.
    ValueError
        If it names no file (``"."``, ``".."``, ``"/"``).
    """
    if not isinstance(path, (str, os.PathLike)) or os.fspath(path) == "":
        raise TypeError(f"path must be a non-empty path, got {path!r}")
    given = Path(path)
    if given.name in ("", ".."):
        raise ValueError(f"path must name a file, got {os.fspath(path)!r}")
    return given if given.suffix == ".npz" else given.with_name(given.name + ".npz")


def _canonical(meta: dict) -> bytes:
    return json.dumps(meta, sort_keys=True, separators=(",", ":")).encode()


def _array_digest(arr: NDArray) -> str:
    return hashlib.sha256(np.ascontiguousarray(arr).tobytes()).hexdigest()


def _index_dtype(n_controls: int) -> np.dtype:
    return np.dtype(np.int16 if n_controls <= np.iinfo(np.int16).max + 1 else np.int32)


def _checked_arrays(
    values: NDArray, actions: NDArray, shape: tuple[int, ...], n_controls: int
) -> tuple[NDArray, NDArray]:
    """``values`` and ``actions`` as arrays, checked to fit ``shape`` and the controls."""
    values = np.asarray(values)
    actions = np.asarray(actions)
    if values.size != math.prod(shape) or actions.size != math.prod(shape):
        raise ValueError(
            f"values and actions must have {math.prod(shape)} entries {shape}, got shapes "
            f"{values.shape} and {actions.shape}"
        )
    if not np.issubdtype(values.dtype, np.floating):
        raise TypeError(f"values must be a float array, got dtype {values.dtype}")
    if not np.issubdtype(actions.dtype, np.integer):
        raise TypeError(
            f"actions must be an integer array of control indices, got dtype {actions.dtype}"
        )
    if not np.all(np.isfinite(values)):
        raise ValueError("values must be finite")
    low, high = int(actions.min()), int(actions.max())
    if low < 0 or high >= n_controls:
        raise ValueError(
            f"actions must be control indices in [0, {n_controls}), got values in [{low}, {high}]"
        )
    return values, actions


class Policy:
    """A solved GPI policy in the ``sim`` controller protocol.

    Parameters
    ----------
    scenario : Scenario
        The scenario the values were solved for.
    grid : Grid
    params : Parameters
    values : ndarray, shape (n_t, N) or (n_t, n_theta, n_x, n_y)
        The value function.
    actions : integer ndarray, shape (n_t, N) or (n_t, n_theta, n_x, n_y)
        The greedy control indices ``iv * n_w + iw`` on the grid, in ``[0, n_controls)``.
    result : SolveResult, optional
        How the values were obtained.
    lookahead : bool
        Lookahead on the interpolated values (default) or nearest-node lookup.
    candidates : (int, int)
        Speeds x turn rates of the lookahead's candidate controls, each >= 2, their
        product at most :data:`MAX_CANDIDATES` (10,000); default
        :data:`DEFAULT_CANDIDATES`.
    safety_margin : float, optional
        Clearance in metres below which a predicted position is rejected; by default the
        MDP's own, ``params.margin(scenario.noise_std)`` (0.18 m on the course). A margin
        above the MDP's lets the values lead into states the lookahead then refuses.
    quadrature : int
        Gauss-Hermite points per position axis, 1 to 9, of the noise expectation of the
        values at the end of the lookahead; 1 uses the predicted mean only.
    horizon : {1, 2}
        Steps of the lookahead.
    prune : int
        With ``horizon=2``, how many of the best one-step candidates get the two-step score.

    Calling ``policy(k, x)`` returns a control (v, w) of shape (2,) within the scenario's
    limits; :meth:`step_info` describes the last call. The step ``k`` (here and in
    :meth:`error`, :meth:`value`, :meth:`grid_action`, :meth:`lookahead_values`) must be
    an int >= 0, Python or numpy (:func:`sim.simulate.check_step`: a bool, float or str
    is a ``TypeError``). ``scenario`` is public, so :func:`sim.simulate` refuses to run
    the policy on a scenario posing another problem
    (:func:`sim.simulate.check_controller_scenario`).
    """

    def __init__(
        self,
        scenario: Scenario,
        grid: Grid,
        params: Parameters,
        values: NDArray,
        actions: NDArray,
        result: SolveResult | None = None,
        *,
        lookahead: bool = True,
        candidates: tuple[int, int] = DEFAULT_CANDIDATES,
        safety_margin: float | None = None,
        quadrature: int = DEFAULT_QUADRATURE,
        horizon: int = DEFAULT_HORIZON,
        prune: int = DEFAULT_PRUNE,
    ) -> None:
        check_instance("scenario", scenario, Scenario, "a sim.Scenario")
        check_instance("grid", grid, Grid, "a gpi.Grid")
        check_instance("params", params, Parameters, "a gpi.Parameters")
        self.fingerprint = mdp_fingerprint(scenario)
        self.scenario = scenario
        self.grid = grid
        self.params = params
        #: Whether the slices cycle (a periodic reference) or are the run's steps 0 .. T
        #: (finite-horizon backward induction, :mod:`gpi.backward`).
        #: Moving obstacles are solved over the run's steps even on a periodic reference.
        self.periodic = scenario.period is not None and not scenario.moving_obstacles
        self.n_t = scenario.period if self.periodic else scenario.steps + 1
        shape = (self.n_t, *grid.slice_shape)
        values, actions = _checked_arrays(values, actions, shape, grid.n_controls)
        self.values = values.astype(_VALUES_DTYPE).reshape(shape)
        self.actions = actions.astype(_index_dtype(grid.n_controls)).reshape(shape)
        self.result = result
        opts = _check_options(
            {
                "lookahead": lookahead,
                "candidates": candidates,
                "safety_margin": safety_margin,
                "quadrature": quadrature,
                "horizon": horizon,
                "prune": prune,
            }
        )
        self.lookahead: bool = opts["lookahead"]
        self.candidates: tuple[int, int] = opts["candidates"]
        margin = opts["safety_margin"]
        if margin is None:
            margin = params.margin(scenario.noise_std)
        self.safety_margin: float = margin
        self.quadrature: int = opts["quadrature"]
        self.horizon: int = opts["horizon"]
        self.prune: int = opts["prune"]

        self._prepare_lookahead()
        self._info = self._empty_info()

    def _prepare_lookahead(self) -> None:
        """The interpolator, padded values, references and candidate sets of the lookahead."""
        self._interp = _Interpolator(self.grid)
        self._padded = _Interpolator.pad(self.values)
        self._refs = self.scenario.references(np.arange(self.n_t + int(self.periodic)))
        v, w = self.grid.control_values(self.scenario.v_range, self.scenario.w_range)
        gv, gw = np.meshgrid(v, w, indexing="ij")
        self._grid_controls = np.stack([gv.ravel(), gw.ravel()], axis=-1)
        self._grid_control_cost = _quadratic_form(self.params.R, self._grid_controls)
        self._candidates = _control_product(*self.candidates, self.scenario)
        self._escape = escape_sequences(self.scenario, ESCAPE_STEPS)
        self._control_cost = _quadratic_form(self.params.R, self._candidates)
        nodes, weights = hermegauss(self.quadrature)
        weights = weights / weights.sum()
        sx, sy, _ = self.scenario.noise_std
        ox, oy = np.meshgrid(sx * nodes, sy * nodes, indexing="ij")
        self._noise_offsets = np.stack([ox.ravel(), oy.ravel(), np.zeros(ox.size)], axis=-1)
        self._noise_weights = np.outer(weights, weights).ravel()

    def __repr__(self) -> str:
        return (
            f"Policy(scenario={self.scenario.name!r}, n_t={self.n_t}, grid={self.grid}, "
            f"lookahead={self.lookahead}, horizon={self.horizon})"
        )

    # ---------------------------------------------------------------- evaluation

    @property
    def last_step(self) -> int | None:
        """The last step k the policy decides at: None when its slices cycle (any k), else
        T − 1, T the run length it was solved for (its slices are steps 0 ... T)."""
        return None if self.periodic else self.n_t - 2

    def slice_index(self, k: int) -> int:
        """The time slice of step ``k``: ``k mod n_t`` for a periodic reference, else
        ``min(k, T)`` (past the run's last step the terminal slice, whose reference is
        held at its last point)."""
        return k % self.n_t if self.periodic else min(k, self.n_t - 1)

    def error(self, k: int, x: NDArray) -> NDArray[np.float64]:
        """The error state ``(p - r_t, wrap(theta - alpha_t))`` at step ``k``."""
        k = check_step(k)
        return self._error(np.asarray(x, dtype=float), self.slice_index(k))

    def _error(self, x: NDArray, t: int) -> NDArray[np.float64]:
        r = self._refs[t]
        e = np.empty(x.shape)
        e[..., 0] = x[..., 0] - r[0]
        e[..., 1] = x[..., 1] - r[1]
        e[..., 2] = wrap_angle(x[..., 2] - r[2])
        return e

    def value(self, k: int, x: NDArray) -> float:
        """The interpolated value of state ``x`` at step ``k``."""
        k = check_step(k)
        t = self.slice_index(k)
        return float(self._interp(self._padded[t], self.error(k, x)))

    def _expected_value(self, t: int, x_next: NDArray) -> NDArray[np.float64]:
        """``E[V_t(error(x_next) + w)]`` over the position noise, shape ``x_next.shape[:-1]``."""
        e = self._error(x_next, t)
        if self.quadrature == 1:
            return self._interp(self._padded[t], e)
        points = self._interp(self._padded[t], e[..., None, :] + self._noise_offsets)
        return points @ self._noise_weights

    def _clearance(self, p: NDArray, k: int) -> NDArray[np.float64]:
        """The clearance of positions ``p`` at step ``k`` (moving obstacles where they are)."""
        if not self.scenario.moving_obstacles:
            return self.scenario.clearance(p)
        return self.scenario.clearance(p, k=k)

    def _state_cost(self, t: int, x: NDArray, k: int | None = None) -> NDArray[np.float64]:
        """The MDP's state cost at continuous states ``x`` (..., 3) of slice ``t`` (at step
        ``k``, ``t`` by default, for the moving obstacles)."""
        e = self._error(x, t)
        p = self.params
        cost = _quadratic_form(p.Q, e[..., :2]) + p.q * (1.0 - np.cos(e[..., 2])) ** 2
        clearance = self._clearance(x[..., :2], t if k is None else k)
        return cost + collision_penalty(clearance, p, p.margin(self.scenario.noise_std))

    def grid_action(self, k: int, x: NDArray) -> NDArray[np.float64]:
        """The greedy grid control of the node nearest to the error of ``x`` at step ``k``."""
        k = check_step(k)
        e = self.error(k, x)
        i = int(np.abs(self.grid.x_nodes - e[0]).argmin())
        j = int(np.abs(self.grid.y_nodes - e[1]).argmin())
        d = np.abs(wrap_angle(self.grid.theta_nodes - e[2]))
        a = self.actions[self.slice_index(k), int(d.argmin()), i, j]
        return self._grid_controls[a].copy()

    @property
    def candidate_controls(self) -> NDArray[np.float64]:
        """The (m, 2) candidate controls (v, ω) the lookahead scores, a read-only array.

        The product of ``candidates`` speeds and turn rates over the scenario's limits.
        """
        view = self._candidates.view()
        view.setflags(write=False)
        return view

    def lookahead_values(self, k: int, x: NDArray, controls: NDArray) -> NDArray[np.float64]:
        """The lookahead score of each of ``controls`` (m, 2) from state ``x`` at step ``k``.

        The score of :attr:`horizon` steps (lower is better); safety is not applied.
        """
        k = check_step(k)
        x = np.asarray(x, dtype=float)
        controls = np.atleast_2d(np.asarray(controls, dtype=float))
        return self._scores(k, x, controls, step(x, controls, self.scenario.dt))

    def _scores(self, k: int, x: NDArray, controls: NDArray, x_next: NDArray) -> NDArray:
        gamma = self.params.gamma
        t1 = self.slice_index(k + 1)
        cost = _quadratic_form(self.params.R, controls)
        if self.horizon == 1:
            return cost + gamma * self._expected_value(t1, x_next)
        t2 = self.slice_index(k + 2)
        m, n = len(x_next), len(self._grid_controls)
        x2 = step(
            np.broadcast_to(x_next[:, None, :], (m, n, 3)),
            np.broadcast_to(self._grid_controls, (m, n, 2)),
            self.scenario.dt,
        )
        second = self._grid_control_cost + gamma * self._expected_value(t2, x2)
        unsafe = self._clearance(x2[..., :2], k + 2) < self.safety_margin
        second = second + self.params.collision_cost * unsafe
        return cost + gamma * (self._state_cost(t1, x_next, k + 1) + second.min(axis=1))

    def __call__(self, k: int, x: NDArray) -> NDArray[np.float64]:
        k = check_step(k)
        last = self.last_step
        if last is not None and k > last:
            raise ValueError(
                f"k must be <= {last}: the policy was solved for a run of {last + 1} steps "
                f"of scenario {self.scenario.name!r} (solve it for the run's steps), got {k}"
            )
        x = check_state(x)
        if not self.lookahead:
            u = self.grid_action(k, x)
            clearance = float(self._clearance(step(x, u, self.scenario.dt)[:2], k + 1))
            safe = clearance >= self.safety_margin
            self._info = {
                "value": float(self.lookahead_values(k, x, u)[0]),
                "candidates_safe": int(safe),
                "fallback": "",  # the grid's action is returned either way
                "clearance": clearance,
            }
            return u
        cand = self._candidates
        nxt = step(x, cand, self.scenario.dt)  # (m, 3)
        clearance = self._clearance(nxt[:, :2], k + 1)
        safe = clearance >= self.safety_margin
        n_safe = int(safe.sum())
        if n_safe == 0:
            # Every candidate's next position is inside the margin: leave by the escape
            # sequence that keeps the most room after the noise of the next few steps
            # (the largest next clearance alone ties all the turns in place, and the
            # noise random-walks a robot that lingers there).
            sc = self.scenario
            margins = escape_margins(sc, x, self._escape, ESCAPE_BACKOFF, k=k)
            scale = max(escape.position_noise(sc), escape.MIN_AWAY_SCALE)
            away = away_heading(x[:2], sc.bounds, sc.obstacles_at(k + 1), scale)
            u = self._escape[best_escape(margins, self._escape, float(x[2]), sc.dt, away), 0].copy()
            u_next = step(x, u, self.scenario.dt)
            self._info = {
                "value": float(self._scores(k, x, u[None], u_next[None])[0]),
                "candidates_safe": 0,
                "fallback": Fallback.ESCAPE.value,
                "clearance": float(self._clearance(u_next[:2], k + 1)),
            }
            return u
        elif self.horizon == 1:
            cost = np.where(safe, self._one_step(k, nxt), np.inf)
            best = int(cost.argmin())
            score = float(cost[best])
        else:
            cost = np.where(safe, self._one_step(k, nxt), np.inf)
            keep = min(self.prune, n_safe)
            short = np.argpartition(cost, keep - 1)[:keep]
            scores = self._scores(k, x, cand[short], nxt[short])
            best = int(short[scores.argmin()])
            score = float(scores.min())
        self._info = {
            "value": score,
            "candidates_safe": n_safe,
            "fallback": "",
            "clearance": float(clearance[best]),
        }
        return cand[best].copy()

    def _one_step(self, k: int, x_next: NDArray) -> NDArray[np.float64]:
        t1 = self.slice_index(k + 1)
        return self._control_cost + self.params.gamma * self._expected_value(t1, x_next)

    @staticmethod
    def _empty_info() -> dict[str, int | float | str]:
        return {"value": math.nan, "candidates_safe": 0, "fallback": "", "clearance": math.nan}

    def reset(self) -> None:
        """Forget the diagnostics of the previous call (the policy itself has no state)."""
        self._info = self._empty_info()

    def step_info(self) -> dict[str, int | float | str]:
        """Diagnostics of the most recent call (the same keys at every call).

        Returns
        -------
        dict
            ``value`` (float): the lookahead score of the returned control (lower is
            better); ``candidates_safe`` (int): candidates whose predicted clearance is at
            least the safety margin (0 or 1 for the grid lookup); ``fallback`` (str):
            ``"escape"`` (:class:`sim.safety.Fallback`) when none was and the escape
            sequence's first control was taken, else ``""``; ``clearance``
            (float): the returned control's predicted clearance in metres. NaN / 0 / ""
            before the first call.
        """
        return dict(self._info)

    # ---------------------------------------------------------------- persistence

    def _options(self) -> dict[str, Any]:
        return {
            "lookahead": self.lookahead,
            "candidates": list(self.candidates),
            "safety_margin": self.safety_margin,
            "quadrature": self.quadrature,
            "horizon": self.horizon,
            "prune": self.prune,
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Save to ``path`` (.npz): values, actions, grid, parameters, MDP fingerprint.

        The meta records the shape, dtype and SHA-256 of each array and a checksum of the
        canonical meta JSON, which :meth:`load` verifies. The file is written atomically
        (:func:`sim.cache.write_atomic`): a process loading it meanwhile reads the old file
        or the new one, never half of one.

        Returns
        -------
        Path
            The file written, :func:`policy_path` of ``path``: ``path`` if its name ends
            in ``.npz``, else ``path`` with ``.npz`` appended (``a.NPZ`` is written as
            ``a.NPZ.npz``, ``b.txt`` as ``b.txt.npz``); :meth:`load` applies the same rule.

        Raises
        ------
        TypeError, ValueError
            For a ``path`` :func:`policy_path` refuses.
        OSError
            If the file cannot be written (no temporary file is left behind, and a file
            already at ``path`` is left as it was).
        """
        path = policy_path(path)
        arrays = {"values": self.values, "actions": self.actions}
        meta = {
            "format": "gpi.Policy",
            "version": FORMAT_VERSION,
            "fingerprint": self.fingerprint,
            "scenario": self.scenario.name,
            "n_t": self.n_t,
            "grid": self.grid.to_dict(),
            "params": self.params.to_dict(),
            "options": self._options(),
            "result": None if self.result is None else jsonable(dict(self.result)),
            "arrays": {
                name: {
                    "shape": list(arr.shape),
                    "dtype": arr.dtype.str,
                    "sha256": _array_digest(arr),
                }
                for name, arr in arrays.items()
            },
        }
        meta["checksum"] = hashlib.sha256(_canonical(meta)).hexdigest()
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays, meta=np.array(json.dumps(meta)))
        write_atomic(path, buffer.getvalue(), prefix=".policy-")
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, scenario: Scenario, **options: Any) -> Policy:
        """Load a policy saved by :meth:`save` for ``scenario``.

        Parameters
        ----------
        path : path-like
            The file read is :func:`policy_path` of it, as :meth:`save` writes: ``.npz``
            is appended to a name that does not end in ``.npz``.
        scenario : Scenario
            Must pose the MDP the policy was solved for (:func:`gpi.mdp_fingerprint`); its
            ``x0`` and name may differ, and its ``steps`` when the reference is periodic
            without moving obstacles (the cyclic policy's slices repeat). A
            finite-horizon policy (a reference that is not periodic, or moving obstacles:
            :mod:`gpi.backward`) is solved over the run's steps, so there ``steps`` must be
            the same too.
        **options
            Override the saved ``lookahead``, ``candidates``, ``safety_margin``,
            ``quadrature``, ``horizon`` or ``prune``.

        Raises
        ------
        TypeError
            For an unknown keyword, a scenario that is not a :class:`sim.Scenario`, or a
            ``path`` that is not a non-empty path (:func:`policy_path`).
        ValueError
            For a bad option value (naming it; ``candidates`` beyond
            :data:`MAX_CANDIDATES` included) or a ``path`` naming no file.
        PolicyFileError
            (a ValueError) if the file is missing, corrupt, altered or not a gpi policy;
            the message names what does not match.
        ScenarioMismatchError
            (a PolicyFileError) if it was solved for an MDP of another scenario; the
            message says what differs: for a finite-horizon policy whose scenario differs
            only in ``steps``, the two step counts.
        """
        overrides = _check_options(options)
        given = path
        path = policy_path(path)
        check_instance("scenario", scenario, Scenario, "a sim.Scenario")
        fingerprint = mdp_fingerprint(scenario)
        arrays, meta = _read(path, given)
        _verify(path, arrays, meta)
        if meta["fingerprint"] != fingerprint:
            raise ScenarioMismatchError(
                f"{path} was solved for scenario {meta.get('scenario')!r} whose MDP has "
                f"fingerprint {meta['fingerprint']!r}, not for {scenario.name!r} "
                f"({fingerprint!r}): {_mismatch(scenario, meta)}"
            )
        grid, params, stored, result = _parse_meta(path, meta, arrays)
        stored.update(overrides)
        return cls(scenario, grid, params, arrays["values"], arrays["actions"], result, **stored)


def _finite_horizon(scenario: Scenario) -> bool:
    """Whether ``scenario``'s policy is solved over its run's steps (:mod:`gpi.backward`)."""
    return scenario.period is None or bool(scenario.moving_obstacles)


def _mismatch(scenario: Scenario, meta: dict) -> str:
    """What differs between ``scenario`` and the one a verified policy file was solved for.

    A finite-horizon file holds ``steps + 1`` slices (``n_t``): when the scenario with the
    file's steps has the file's fingerprint, only ``steps`` differs.
    """
    n_t = meta.get("n_t")
    if _finite_horizon(scenario) and isinstance(n_t, int) and n_t - 1 != scenario.steps:
        try:
            same = mdp_fingerprint(scenario.replace(steps=n_t - 1)) == meta["fingerprint"]
        except (TypeError, ValueError):
            same = False
        if same:
            return (
                f"only steps differs: the file was solved for a run of {n_t - 1} steps, "
                f"the scenario has steps={scenario.steps}; a finite-horizon policy (a "
                "reference that is not periodic, or moving obstacles) is solved over the "
                "run's steps, so use it for runs of that length or solve one for "
                f"{scenario.steps} steps"
            )
    if _finite_horizon(scenario):
        covered = (
            "its steps, reference over the run, moving obstacles, obstacles, bounds, dt, "
            "noise or limits differ"
        )
    else:
        covered = (
            "its reference over one period, period, obstacles, bounds, dt, noise or limits differ"
        )
    if isinstance(n_t, int):
        n = scenario.steps + 1 if _finite_horizon(scenario) else scenario.period
        covered += f" (the file holds {n_t} time slices, this scenario has {n})"
    return covered


def _read(path: Path, given: str | os.PathLike | None = None) -> tuple[dict[str, NDArray], dict]:
    try:
        with open_archive(path) as data:
            arrays = {name: data[name] for name in _ARRAYS}
            meta = json.loads(str(data["meta"]))
    except FileNotFoundError:
        appended = given is not None and os.fspath(given) != os.fspath(path)
        note = f" (.npz appended to {os.fspath(given)!r}, as Policy.save does)" if appended else ""
        raise PolicyFileError(f"no policy file at {path}{note}") from None
    except IsADirectoryError:
        raise PolicyFileError(f"{path} is a directory, not a gpi policy file") from None
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise PolicyFileError(f"{path} is not a readable gpi policy file: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != "gpi.Policy":
        raise PolicyFileError(f"{path} is not a gpi policy file (no gpi.Policy header)")
    if meta.get("version") != FORMAT_VERSION:
        raise PolicyFileError(
            f"{path} has policy format version {meta.get('version')!r}, "
            f"this gpi reads version {FORMAT_VERSION}"
        )
    return arrays, meta


def _verify(path: Path, arrays: dict[str, NDArray], meta: dict) -> None:
    """Check the meta checksum, then each array's shape, dtype and digest against the meta."""
    stored = meta.get("checksum")
    body = {key: value for key, value in meta.items() if key != "checksum"}
    if not isinstance(stored, str) or hashlib.sha256(_canonical(body)).hexdigest() != stored:
        raise PolicyFileError(
            f"{path}: the metadata checksum does not match (the meta was edited or damaged)"
        )
    records = meta.get("arrays")
    if not isinstance(records, dict) or set(records) != set(_ARRAYS):
        raise PolicyFileError(f"{path}: the meta does not describe the arrays {_ARRAYS}")
    for name in _ARRAYS:
        arr, record = arrays[name], records[name]
        if not isinstance(record, dict):
            raise PolicyFileError(f"{path}: the meta record of {name} is not a mapping")
        if list(arr.shape) != record.get("shape"):
            raise PolicyFileError(
                f"{path}: {name} has shape {list(arr.shape)}, the meta says {record.get('shape')}"
            )
        if arr.dtype.str != record.get("dtype"):
            raise PolicyFileError(
                f"{path}: {name} has dtype {arr.dtype.str}, the meta says {record.get('dtype')}"
            )
        if _array_digest(arr) != record.get("sha256"):
            raise PolicyFileError(
                f"{path}: the {name} checksum does not match its meta (the array was altered)"
            )


def _parse_meta(path: Path, meta: dict, arrays: dict[str, NDArray]):
    """Grid, parameters, stored options and result from a verified meta."""
    try:
        grid = Grid(**meta["grid"])
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyFileError(f"{path}: bad grid in the meta: {exc}") from None
    try:
        params = Parameters(**meta["params"])
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyFileError(f"{path}: bad params in the meta: {exc}") from None
    n_t = meta.get("n_t")
    shape = [n_t, *grid.slice_shape]
    for name in _ARRAYS:
        if list(arrays[name].shape) != shape:
            raise PolicyFileError(
                f"{path}: {name} has shape {list(arrays[name].shape)}, but the meta's n_t and "
                f"grid (n_theta={grid.n_theta}, n_x={grid.n_x}, n_y={grid.n_y}) give {shape}"
            )
    if arrays["values"].dtype != _VALUES_DTYPE:
        raise PolicyFileError(f"{path}: values must be float32, got {arrays['values'].dtype}")
    actions = arrays["actions"]
    if not np.issubdtype(actions.dtype, np.integer):
        raise PolicyFileError(
            f"{path}: actions must be integer control indices, got dtype {actions.dtype}"
        )
    if actions.size and (actions.min() < 0 or actions.max() >= grid.n_controls):
        raise PolicyFileError(
            f"{path}: actions hold indices in [{actions.min()}, {actions.max()}], outside the "
            f"grid's [0, {grid.n_controls}) controls"
        )
    if not np.all(np.isfinite(arrays["values"])):
        raise PolicyFileError(f"{path}: values are not all finite")
    stored = meta.get("options")
    if not isinstance(stored, dict) or set(stored) != set(OPTIONS):
        raise PolicyFileError(f"{path}: the meta's options must be exactly {OPTIONS}")
    stored = dict(stored)
    if isinstance(stored["candidates"], list):
        stored["candidates"] = tuple(stored["candidates"])
    try:
        stored = _check_options(stored)
    except (TypeError, ValueError) as exc:
        raise PolicyFileError(f"{path}: bad option in the meta: {exc}") from None
    try:
        result = None if meta.get("result") is None else SolveResult(meta["result"])
    except (TypeError, ValueError) as exc:
        raise PolicyFileError(f"{path}: bad result in the meta: {exc}") from None
    return grid, params, stored, result
