"""The solved policy: a controller on continuous states, saved and loaded as .npz.

On a continuous state the policy looks one step ahead: for each candidate control (a
product set, by default finer than the MDP's control grid) it predicts the noise-free next
state with the shared model, takes the expectation of the interpolated value function
``V_{t+1}`` over the position noise (3-point Gauss-Hermite per axis) and picks the control
of least ``u' R u + gamma E[V_{t+1}]``. Candidates whose predicted position has clearance
below ``safety_margin`` are rejected; if every candidate is, the one with the largest
predicted clearance is taken. ``lookahead=False`` gives the plain nearest-node lookup of
the greedy grid policy.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from gpi.exceptions import PolicyFileError, ScenarioMismatchError
from gpi.grid import Grid
from gpi.mdp import Parameters
from gpi.result import SolveResult
from sim.evaluate import jsonable
from sim.model import step, wrap_angle
from sim.scenario import Scenario

__all__ = ["Policy", "interpolate"]

FORMAT_VERSION = 1
_GH_NODES = np.array([-math.sqrt(3.0), 0.0, math.sqrt(3.0)])
_GH_WEIGHTS = np.array([1.0 / 6.0, 2.0 / 3.0, 1.0 / 6.0])


def _axis_cell(nodes: NDArray, x: NDArray) -> tuple[NDArray, NDArray]:
    """Left node index and fraction of ``x`` on a bounded axis (clamped at the ends)."""
    i = np.clip(np.searchsorted(nodes, x, side="right") - 1, 0, nodes.size - 2)
    f = np.clip((x - nodes[i]) / (nodes[i + 1] - nodes[i]), 0.0, 1.0)
    return i, f


def _periodic_cell(nodes: NDArray, x: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Left and right node indices and fraction on the periodic heading axis."""
    ext = np.append(nodes, nodes[0] + 2.0 * np.pi)
    x = nodes[0] + np.mod(x - nodes[0], 2.0 * np.pi)
    k = np.clip(np.searchsorted(ext, x, side="right") - 1, 0, nodes.size - 1)
    f = np.clip((x - ext[k]) / (ext[k + 1] - ext[k]), 0.0, 1.0)
    return k, (k + 1) % nodes.size, f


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
    error = np.asarray(error, dtype=float)
    i, fx = _axis_cell(grid.x_nodes, error[..., 0])
    j, fy = _axis_cell(grid.y_nodes, error[..., 1])
    k0, k1, fth = _periodic_cell(grid.theta_nodes, error[..., 2])
    out = np.zeros(error.shape[:-1])
    for k, wk in ((k0, 1.0 - fth), (k1, fth)):
        out += wk * (
            (1.0 - fx) * ((1.0 - fy) * values[k, i, j] + fy * values[k, i, j + 1])
            + fx * ((1.0 - fy) * values[k, i + 1, j] + fy * values[k, i + 1, j + 1])
        )
    return out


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
    actions : ndarray, shape (n_t, N) or (n_t, n_theta, n_x, n_y)
        The greedy control indices ``iv * n_w + iw`` on the grid.
    result : SolveResult, optional
        How the values were obtained.
    lookahead : bool
        One-step lookahead on the interpolated values (default) or nearest-node lookup.
    candidates : (int, int)
        Speeds x turn rates of the lookahead's candidate controls, each >= 2.
    safety_margin : float, optional
        Clearance in metres below which a predicted position is rejected; by default the
        MDP's ``params.safety_margin``.

    Calling ``policy(k, x)`` returns a control (v, w) of shape (2,) within the scenario's
    limits.
    """

    def __init__(
        self,
        scenario: Scenario,
        grid: Grid,
        params: Parameters,
        values: NDArray,
        actions: NDArray,
        result=None,
        *,
        lookahead: bool = True,
        candidates: tuple[int, int] = (11, 21),
        safety_margin: float | None = None,
    ) -> None:
        if not isinstance(scenario, Scenario):
            raise TypeError(f"scenario must be a sim.Scenario, got {type(scenario).__name__}")
        if scenario.period is None:
            raise ValueError("scenario.reference must be periodic (period not None) for gpi")
        self.scenario = scenario
        self.grid = grid
        self.params = params
        self.n_t = scenario.period
        shape = (self.n_t, *grid.slice_shape)
        values = np.asarray(values, dtype=np.float32)
        actions = np.asarray(actions)
        if values.size != math.prod(shape) or actions.size != math.prod(shape):
            raise ValueError(
                f"values and actions must have {math.prod(shape)} entries {shape}, got shapes "
                f"{values.shape} and {actions.shape}"
            )
        if not np.all(np.isfinite(values)):
            raise ValueError("values must be finite")
        if actions.min() < 0 or actions.max() >= grid.n_controls:
            raise ValueError(f"actions must be control indices in [0, {grid.n_controls})")
        self.values = values.reshape(shape)
        self.actions = actions.astype(np.int16).reshape(shape)
        self.result = result
        self.lookahead = bool(lookahead)
        if (
            len(candidates) != 2
            or any(isinstance(c, bool) or not isinstance(c, (int, np.integer)) for c in candidates)
            or min(candidates) < 2
        ):
            raise ValueError(f"candidates must be two ints >= 2, got {candidates!r}")
        self.candidates = (int(candidates[0]), int(candidates[1]))
        margin = params.safety_margin if safety_margin is None else float(safety_margin)
        if not (math.isfinite(margin) and margin >= 0):
            raise ValueError(f"safety_margin must be a finite number >= 0, got {safety_margin!r}")
        self.safety_margin = margin
        self.fingerprint = scenario.fingerprint()
        self._refs = scenario.references(np.arange(self.n_t + 1))
        v, w = grid.control_values(scenario.v_range, scenario.w_range)
        gv, gw = np.meshgrid(v, w, indexing="ij")
        self._grid_controls = np.stack([gv.ravel(), gw.ravel()], axis=-1)
        cv = np.linspace(*scenario.v_range, self.candidates[0])
        cw = np.linspace(*scenario.w_range, self.candidates[1])
        uv, uw = np.meshgrid(cv, cw, indexing="ij")
        self._candidates = np.stack([uv.ravel(), uw.ravel()], axis=-1)
        r = np.array(params.R)
        self._control_cost = np.einsum("mi,ij,mj->m", self._candidates, r, self._candidates)
        sx, sy, _ = scenario.noise_std
        ox, oy = np.meshgrid(sx * _GH_NODES, sy * _GH_NODES, indexing="ij")
        self._noise_offsets = np.stack([ox.ravel(), oy.ravel(), np.zeros(ox.size)], axis=-1)
        self._noise_weights = np.outer(_GH_WEIGHTS, _GH_WEIGHTS).ravel()

    def __repr__(self) -> str:
        return (
            f"Policy(scenario={self.scenario.name!r}, n_t={self.n_t}, grid={self.grid}, "
            f"lookahead={self.lookahead})"
        )

    def error(self, k: int, x: NDArray) -> NDArray[np.float64]:
        """The error state ``(p - r_t, wrap(theta - alpha_t))`` at step ``k``."""
        r = self._refs[k % self.n_t]
        x = np.asarray(x, dtype=float)
        return np.array([x[0] - r[0], x[1] - r[1], float(wrap_angle(x[2] - r[2]))])

    def value(self, k: int, x: NDArray) -> float:
        """The interpolated value of state ``x`` at step ``k``."""
        t = k % self.n_t
        return float(interpolate(self.values[t], self.grid, self.error(k, x)))

    def grid_action(self, k: int, x: NDArray) -> NDArray[np.float64]:
        """The greedy grid control of the node nearest to the error of ``x`` at step ``k``."""
        e = self.error(k, x)
        i = int(np.abs(self.grid.x_nodes - e[0]).argmin())
        j = int(np.abs(self.grid.y_nodes - e[1]).argmin())
        d = np.abs(wrap_angle(self.grid.theta_nodes - e[2]))
        a = self.actions[k % self.n_t, int(d.argmin()), i, j]
        return self._grid_controls[a].copy()

    def __call__(self, k: int, x: NDArray) -> NDArray[np.float64]:
        x = np.asarray(x, dtype=float)
        if x.shape != (3,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x must be 3 finite numbers, got {x!r}")
        if not self.lookahead:
            return self.grid_action(k, x)
        cand = self._candidates
        nxt = step(x, cand, self.scenario.dt)  # (m, 3)
        tn = (k + 1) % self.n_t
        r = self._refs[tn]
        err = np.empty_like(nxt)
        err[:, 0] = nxt[:, 0] - r[0]
        err[:, 1] = nxt[:, 1] - r[1]
        err[:, 2] = wrap_angle(nxt[:, 2] - r[2])
        expected = interpolate(self.values[tn], self.grid, err[:, None, :] + self._noise_offsets)
        cost = self._control_cost + self.params.gamma * (expected @ self._noise_weights)
        clearance = self.scenario.clearance(nxt[:, :2])
        safe = clearance >= self.safety_margin
        if safe.any():
            best = int(np.where(safe, cost, np.inf).argmin())
        else:
            best = int(clearance.argmax())
        return cand[best].copy()

    # ---------------------------------------------------------------- persistence

    def save(self, path: str | os.PathLike) -> Path:
        """Save to ``path`` (.npz): values, actions, grid, parameters, scenario fingerprint.

        Returns
        -------
        Path
            The file written (numpy adds ``.npz`` if missing).
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        meta = {
            "format": "gpi.Policy",
            "version": FORMAT_VERSION,
            "fingerprint": self.fingerprint,
            "scenario": self.scenario.name,
            "grid": self.grid.to_dict(),
            "params": self.params.to_dict(),
            "lookahead": self.lookahead,
            "candidates": list(self.candidates),
            "safety_margin": self.safety_margin,
            "result": None if self.result is None else jsonable(dict(self.result)),
        }
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            path,
            values=self.values,
            actions=self.actions,
            meta=np.array(json.dumps(meta)),
        )
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, scenario: Scenario, **options) -> Policy:
        """Load a policy saved by :meth:`save` for ``scenario``.

        Parameters
        ----------
        path : path-like
        scenario : Scenario
            Must be the scenario the policy was solved for.
        **options
            Override the saved ``lookahead``, ``candidates`` or ``safety_margin``.

        Raises
        ------
        PolicyFileError
            (a ValueError) if the file is missing, corrupt or not a gpi policy.
        ScenarioMismatchError
            (a PolicyFileError) if it was solved for a different scenario.
        """
        path = Path(path)
        if not isinstance(scenario, Scenario):
            raise TypeError(f"scenario must be a sim.Scenario, got {type(scenario).__name__}")
        try:
            with np.load(path, allow_pickle=False) as data:
                values = data["values"]
                actions = data["actions"]
                meta = json.loads(str(data["meta"]))
        except FileNotFoundError:
            raise PolicyFileError(f"no policy file at {path}") from None
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
            raise PolicyFileError(f"{path} is not a readable gpi policy file: {exc}") from None
        if not isinstance(meta, dict) or meta.get("format") != "gpi.Policy":
            raise PolicyFileError(f"{path} is not a gpi policy file (no gpi.Policy header)")
        if meta.get("version") != FORMAT_VERSION:
            raise PolicyFileError(
                f"{path} has policy format version {meta.get('version')!r}, "
                f"this gpi reads version {FORMAT_VERSION}"
            )
        fingerprint = scenario.fingerprint()
        if meta.get("fingerprint") != fingerprint:
            raise ScenarioMismatchError(
                f"{path} was solved for scenario {meta.get('scenario')!r} with fingerprint "
                f"{meta.get('fingerprint')!r}, not for {scenario.name!r} ({fingerprint!r})"
            )
        try:
            grid = Grid(**meta["grid"])
            params = Parameters(**meta["params"])
            kwargs = {
                "lookahead": meta["lookahead"],
                "candidates": tuple(meta["candidates"]),
                "safety_margin": meta["safety_margin"],
            }
            kwargs.update(options)
            result = None if meta.get("result") is None else SolveResult(meta["result"])
            return cls(scenario, grid, params, values, actions, result=result, **kwargs)
        except (KeyError, TypeError, ValueError) as exc:
            raise PolicyFileError(f"{path} holds an inconsistent gpi policy: {exc}") from None
