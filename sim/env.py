"""A Gymnasium environment for a scenario: :class:`TrackingEnv`, registered as ``SafeTracking-v0``.

Needs the optional dependency gymnasium (``pip install -e ".[gym]"``); ``import sim`` does
not import it: the environment is registered when this module is imported, so either ::

    import sim.env, gymnasium
    env = gymnasium.make("SafeTracking-v0", scenario="slalom")

or, importing the module through Gymnasium's ``module:id`` syntax,
``gymnasium.make("sim.env:SafeTracking-v0", scenario="my.toml")``.

The environment is the same closed loop as :func:`sim.simulate`: the motion noise of an
episode is drawn up front from the generator that ``reset(seed=s)`` seeds, exactly as
``sim.simulate(..., seed=s)`` draws it, and the control is clipped to the limits.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

try:
    import gymnasium as gym
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "sim.env needs gymnasium: pip install -e '.[gym]' (or pip install gymnasium)"
    ) from exc

from sim.model import step, wrap_angle
from sim.obstacles import MAX_MOVING_OBSTACLES
from sim.scenario import Scenario, check_reference_values
from sim.scenarios.registry import make_scenario
from sim.simulate import check_controller_scenario
from sim.validation import (
    WrongTypeError,
    check_bool,
    check_int,
    check_number,
    check_seed,
    check_weight_matrix,
    float_array,
)

__all__ = [
    "ENV_ID",
    "MAX_LOOKAHEAD",
    "MOVING_FEATURES",
    "NOISE_ALLOWANCE",
    "RESET_OPTIONS",
    "TrackingEnv",
]

ENV_ID = "SafeTracking-v0"

#: Largest ``lookahead``: the observation has 6 + 3 ``lookahead`` entries.
MAX_LOOKAHEAD = 10_000

#: Noise standard deviations by which the position bounds of the observation extend the
#: box, on top of the largest move of one step. NumPy's generator (the ziggurat of
#: ``Generator.standard_normal``, which both ``reset`` and :func:`sim.simulate` use) never
#: draws a value beyond 13.8 in magnitude: its tail sample is ``r - log(1 - U) / r`` with
#: r = 3.654 and 1 - U >= 2^-53, at most 3.654 + 36.74 / 3.654 = 13.71.
NOISE_ALLOWANCE = 20.0

#: Entries per observed moving obstacle: its centre relative to the robot in the robot's
#: frame (forward, left), its velocity over the coming step in the robot's frame, its radius.
MOVING_FEATURES = 5

#: The keys ``reset(options=...)`` accepts.
RESET_OPTIONS = ("noise",)


def _as_scenario(scenario: str | os.PathLike | Scenario) -> Scenario:
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, (str, os.PathLike)):
        return make_scenario(scenario)
    raise TypeError(
        "scenario must be a sim.Scenario, a registered name or a .toml path, "
        f"got {type(scenario).__name__}"
    )


class TrackingEnv(gym.Env):
    """Track a scenario's reference with the unicycle, under its motion noise.

    Observation (float64, length 6 + 3 ``lookahead`` + 5 ``moving_observed``):

    - the state (x, y, θ), θ in [−π, π);
    - the tracking error of the current step in the robot's frame: the reference position
      minus the robot's, rotated by −θ (forward, left), and wrap(α − θ);
    - for each of the next ``lookahead`` reference points r_{k+1} … r_{k+lookahead}: its
      position relative to the robot in the robot's frame and wrap(α − θ);
    - for the ``moving_observed`` moving obstacles nearest the robot at step k (nearest
      edge first): the centre minus the robot's position in the robot's frame (forward,
      left), the obstacle's velocity (c_{k+1} − c_k) / dt in the robot's frame, and its
      radius; zeros (radius 0) pad the rows when the scenario has fewer.

    Action: (v, ω) in the Box ``v_range`` × ``w_range``; actions outside it are clipped
    (and counted in ``info["clipped"]``), as :func:`sim.simulate` does.

    Reward: minus the stage cost of the step k → k + 1,
    ``(p − r)ᵀ Q (p − r) + q · wrap(θ − α)² + uᵀ R u`` at the new state and reference
    (the defaults are mpc.CEC's weights), minus ``collision_penalty`` when the new
    position is outside the free space (the moving obstacles where they are at the new
    step). ``terminated`` on a collision, ``truncated`` after
    ``scenario.steps`` steps.

    ``info`` carries the metrics so far, with :class:`sim.Result`'s conventions:
    ``step``, ``error_trans``, ``error_rot``, ``course_error_trans``,
    ``course_error_rot``, ``collisions``, ``min_clearance`` (inf before the first step),
    ``clearance``, ``clipped``, and the exact ``state`` and ``reference``; and ``cost``,
    the Safety-Gymnasium convention: 1.0 if the step ended in a collision (the new
    position outside the free space), else 0.0 (0.0 after ``reset``).

    Observation bounds: every observation an episode can produce lies in
    ``observation_space``. An episode ends at the first step that leaves the free space,
    so every position observed is the box's or at most one step outside it: the box
    padded by ``max |v| dt`` plus :data:`NOISE_ALLOWANCE` times the largest noise
    standard deviation (at least 1 m), a bound NumPy's normal generator cannot exceed.
    Headings lie in [−π, π]. A relative reference position is at most the largest
    distance from a reference point of the episode (k = 0 … ``steps`` + ``lookahead``,
    wherever the reference lies, inside the box or far from it) to that padded box; a
    bound that is not a finite float (a box or reference near 1e308) is ±inf. A moving
    obstacle's relative position is bounded alike by the largest distance of its centres
    (k = 0 … ``steps``) to the padded box, each velocity component by the largest speed
    of the obstacles over the episode, the radius by the largest radius (0 for padding).

    The environment has no controller to check: an agent that is a controller built for
    a scenario (``mpc.CEC``, ``gpi.Policy``, ...) can be checked against the
    environment's with :meth:`check_controller`.

    Parameters
    ----------
    scenario : Scenario, str or path
        A scenario, a registered name (:func:`sim.list_scenarios`) or a ``.toml`` file.
    lookahead : int
        Number of future reference points observed, in [0, :data:`MAX_LOOKAHEAD`].
        Default 5. The reference must be finite at every step observed, up to
        ``steps + lookahead``.
    Q : array_like, (2, 2) or (2,)
        Position error weight, symmetric positive semi-definite. Default diag(1, 1).
    q : float
        Heading error weight, >= 0. Default 0.01.
    R : array_like, (2, 2) or (2,)
        Control weight, symmetric positive semi-definite. Default diag(0.01, 0.003).
    collision_penalty : float
        Subtracted from the reward of a step that ends in a collision, >= 0. Default 100.
    moving_observed : int, optional
        M, the number of nearest moving obstacles observed, in [0,
        :data:`~sim.obstacles.MAX_MOVING_OBSTACLES`]; the scenario's number of moving
        obstacles by default (0 for a static scenario: its observation is unchanged).
    render_mode : None or "rgb_array"
        "rgb_array": :meth:`render` returns an image of the scene and the path so far,
        one frame a step: ``metadata["render_fps"]`` is ``1 / scenario.dt`` (at most 10^6).

    Raises
    ------
    TypeError
        If ``scenario`` is not a Scenario, str or path.
    ValueError
        Naming the parameter and the value: an unknown scenario, ``lookahead`` not an int
        in range, ``Q`` or ``R`` not a symmetric positive semi-definite (2, 2) matrix or
        (2,) diagonal, ``q`` or ``collision_penalty`` not a finite number >= 0, an unknown
        ``render_mode``, or a reference that is not finite at a step observed.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 2}  # noqa: RUF012

    def __init__(
        self,
        scenario: str | os.PathLike | Scenario = "course",
        lookahead: int = 5,
        Q=(1.0, 1.0),
        q: float = 0.01,
        R=(0.01, 0.003),
        collision_penalty: float = 100.0,
        render_mode: str | None = None,
        moving_observed: int | None = None,
    ) -> None:
        self.scenario = _as_scenario(scenario)
        self.lookahead = check_int("lookahead", lookahead, 0)
        if self.lookahead > MAX_LOOKAHEAD:
            raise ValueError(
                f"lookahead must be an int >= 0 and <= MAX_LOOKAHEAD = {MAX_LOOKAHEAD}, "
                f"got {lookahead!r}"
            )
        self.Q = check_weight_matrix("Q", Q, definite=False)
        self.q = check_number("q", q, 0.0)
        self.R = check_weight_matrix("R", R, definite=False)
        self.collision_penalty = check_number("collision_penalty", collision_penalty, 0.0)
        if render_mode is not None and (
            not isinstance(render_mode, str) or render_mode not in self.metadata["render_modes"]
        ):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        # A frame a step in real time (Gymnasium's video recorders play at render_fps).
        fps = 1.0 / self.scenario.dt
        self.metadata = {**type(self).metadata, "render_fps": fps if fps < 1e6 else 1e6}
        n_moving = len(self.scenario.moving_obstacles)
        self.moving_observed = (
            n_moving
            if moving_observed is None
            else check_int("moving_observed", moving_observed, 0, MAX_MOVING_OBSTACLES)
        )

        sc = self.scenario
        lo = np.array([sc.v_range[0], sc.w_range[0]])
        hi = np.array([sc.v_range[1], sc.w_range[1]])
        self.action_space = spaces.Box(lo, hi, dtype=np.float64)
        k_all = np.arange(sc.steps + 1 + self.lookahead)
        self._refs = check_reference_values(sc.references(k_all), k_all)
        # the moving obstacles' centres at k = 0 ... steps + 1, velocities at 0 ... steps
        moving = sc.obstacles_at(np.arange(sc.steps + 2))[:, len(sc.obstacles) :]
        self._moving_centres = moving[:, :, :2]
        self._moving_velocities = np.diff(self._moving_centres, axis=0) / sc.dt
        self._moving_radii = moving[0, :, 2] if n_moving else np.zeros(0)
        self.observation_space = spaces.Box(*self._observation_bounds(), dtype=np.float64)
        self._noise = np.zeros((sc.steps, 3))
        self._k = 0
        self._states = np.empty((sc.steps + 1, 3))
        self._states[0] = sc.x0[0], sc.x0[1], wrap_angle(sc.x0[2])  # render() before reset()
        # Per step k = 1 ... steps: the position and heading errors to r_k (the tracking
        # errors) and to r_{k-1} (the course errors), whether x_k collides; the clearance
        # of x_k from k = 0. Kept as the episode goes, so that info costs O(1) a step.
        self._errors = np.zeros((4, sc.steps + 1))
        self._collided = np.zeros(sc.steps + 1, dtype=bool)
        self._clearances = np.zeros(sc.steps + 1)
        self._clipped = 0
        self._done = True

    # ------------------------------------------------------------------ gymnasium API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """Start an episode at ``scenario.x0``; ``seed`` seeds the episode's noise.

        The noise of the whole episode is drawn here, ``standard_normal((steps, 3)) ·
        noise_std`` from the generator, exactly as ``sim.simulate(..., seed=seed)`` draws
        it (Gymnasium's generator for a seed is ``np.random.default_rng(seed)``'s).
        ``options={"noise": False}`` runs the noise-free model.

        Raises
        ------
        TypeError
            If ``seed`` is not None or an int, ``options`` is not None or a dict, or
            ``options["noise"]`` is not a bool.
        ValueError
            If ``seed`` < 0, or ``options`` has a key other than :data:`RESET_OPTIONS`
            (the message lists them).
        """
        seed = check_seed("seed", seed)
        noise = True
        if options is not None:
            if not isinstance(options, Mapping):
                raise TypeError(
                    f"options must be None or a dict with keys {list(RESET_OPTIONS)}, "
                    f"got {type(options).__name__} {options!r}"
                )
            unknown = [key for key in options if key not in RESET_OPTIONS]
            if unknown:
                raise ValueError(
                    f"unknown reset option(s) {unknown!r}; the options are {list(RESET_OPTIONS)}"
                )
            noise = check_bool("options['noise']", options.get("noise", True))
        super().reset(seed=seed)
        sc = self.scenario
        if noise:
            self._noise = self.np_random.standard_normal((sc.steps, 3)) * np.asarray(sc.noise_std)
        else:
            self._noise = np.zeros((sc.steps, 3))
        self._k = 0
        self._states[0] = sc.x0
        self._states[0, 2] = wrap_angle(sc.x0[2])
        self._record(0)
        self._clipped = 0
        self._done = False
        return self._observation(), self._info()

    def step(self, action) -> tuple[NDArray[np.float64], float, bool, bool, dict[str, Any]]:
        """Apply (v, ω) for one time step.

        Raises
        ------
        RuntimeError
            If the episode is over (or was never started): call :meth:`reset`.
        ValueError
            If ``action`` is not 2 finite numbers (strings and bools are refused; finite
            actions outside the limits are clipped and counted, an int too large for int64
            such as ``2**70`` too, and one beyond the float range is not finite).
        """
        if self._done:
            raise RuntimeError("the episode is over: call reset() before step()")
        u = float_array(action)
        if u is None:
            raise WrongTypeError(f"action must be 2 numbers (v, omega), got {action!r}")
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            raise ValueError(f"action must be 2 finite numbers (v, omega), got {action!r}")
        sc = self.scenario
        u_clipped = sc.clip_control(u)
        self._clipped += bool(np.any(u_clipped != u))
        k = self._k
        x = step(self._states[k], u_clipped, sc.dt, self._noise[k])
        self._states[k + 1] = x
        self._k = k + 1
        ref = self._refs[k + 1]
        e = x[:2] - ref[:2]
        e_theta = float(wrap_angle(x[2] - ref[2]))
        cost = float(e @ self.Q @ e + self.q * e_theta**2 + u_clipped @ self.R @ u_clipped)
        self._record(k + 1)
        collided = bool(self._collided[k + 1])
        reward = -cost - (self.collision_penalty if collided else 0.0)
        terminated = collided
        truncated = not terminated and self._k >= sc.steps
        self._done = terminated or truncated
        info = self._info()
        info["cost"] = 1.0 if collided else 0.0
        return self._observation(), reward, terminated, truncated, info

    def check_controller(self, controller: Any) -> None:
        """Refuse a controller built for a scenario posing another problem than this one's.

        :func:`sim.simulate.check_controller_scenario` against :attr:`scenario`: nothing
        for a controller without a ``scenario`` attribute.

        Raises
        ------
        ValueError
            Naming both scenarios and what differs.
        """
        check_controller_scenario(controller, self.scenario)

    def render(self) -> NDArray[np.uint8] | None:
        """With ``render_mode="rgb_array"``: an image of the scene and the path so far."""
        if self.render_mode is None:
            return None
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        from sim.lab.plot import draw_scene

        sc = self.scenario
        fig = Figure(figsize=(4.0, 4.0), dpi=80)
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        draw_scene(ax, sc, labels=False, step=self._k)
        path = self._states[: self._k + 1]
        ax.plot(path[:, 0], path[:, 1], "-", color="tab:blue", lw=1.2)
        ax.plot(*self._refs[self._k, :2], "o", color="0.4", ms=4)
        ax.plot(*path[-1, :2], "o", color="tab:blue", ms=5)
        ax.set_title(f"{sc.name}: step {self._k}", fontsize=9)
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    # ------------------------------------------------------------------ helpers

    def _observation_bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Bounds containing every observation an episode can produce (class docstring)."""
        sc = self.scenario
        with np.errstate(over="ignore", invalid="ignore"):
            pad = max(abs(sc.v_range[0]), abs(sc.v_range[1])) * sc.dt
            pad = max(pad + NOISE_ALLOWANCE * max(sc.noise_std), 1.0)
            xmin, xmax, ymin, ymax = sc.bounds
            corners_x = np.array([xmin - pad, xmax + pad])
            corners_y = np.array([ymin - pad, ymax + pad])
            # The farthest point of a rectangle from r is one of its corners, in each axis.
            dx = np.abs(self._refs[:, 0, None] - corners_x).max(axis=1)
            dy = np.abs(self._refs[:, 1, None] - corners_y).max(axis=1)
            reach = float(np.hypot(dx, dy).max())
            reach = reach * (1.0 + 1e-9) + 1e-9  # the rounding of the rotation
        if not np.isfinite(reach):
            reach = np.inf
        low = np.tile([-reach, -reach, -np.pi], 2 + self.lookahead)
        high = -low
        low[:3] = corners_x[0], corners_y[0], -np.pi
        high[:3] = corners_x[1], corners_y[1], np.pi
        m = self.moving_observed
        if m:
            move_low, move_high = self._moving_bounds(corners_x, corners_y)
            low = np.concatenate([low, np.tile(move_low, m)])
            high = np.concatenate([high, np.tile(move_high, m)])
        low[~np.isfinite(low)] = -np.inf
        high[~np.isfinite(high)] = np.inf
        return low, high

    def _moving_bounds(
        self, corners_x: NDArray[np.float64], corners_y: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Bounds of one observed moving obstacle's 5 entries (padding rows are zeros)."""
        c = self._moving_centres[:-1].reshape(-1, 2)
        with np.errstate(over="ignore", invalid="ignore"):
            if len(c):
                dx = np.abs(c[:, 0, None] - corners_x).max(axis=1)
                dy = np.abs(c[:, 1, None] - corners_y).max(axis=1)
                reach = float(np.hypot(dx, dy).max()) * (1.0 + 1e-9) + 1e-9
                speed = float(np.hypot(*self._moving_velocities.reshape(-1, 2).T).max())
                speed = speed * (1.0 + 1e-9) + 1e-12
                radius = float(self._moving_radii.max())
            else:
                reach = speed = radius = 0.0
        high = np.array([reach, reach, speed, speed, radius])
        low = np.array([-reach, -reach, -speed, -speed, 0.0])
        return low, high

    def _in_collision(self, p: NDArray[np.float64], k) -> NDArray[np.bool_]:
        sc = self.scenario
        return sc.in_collision(p, k=k) if sc.moving_obstacles else sc.in_collision(p)

    def _moving_observation(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """The nearest ``moving_observed`` moving obstacles' entries (class docstring)."""
        m = self.moving_observed
        out = np.zeros((m, MOVING_FEATURES))
        n = len(self._moving_radii)
        if not n or not m:
            return out.ravel()
        k = self._k
        d = self._moving_centres[k] - x[:2]
        edge = np.hypot(d[:, 0], d[:, 1]) - self._moving_radii
        order = np.argsort(edge, kind="stable")[:m]
        cos, sin = np.cos(x[2]), np.sin(x[2])
        v = self._moving_velocities[k]
        rows = len(order)
        out[:rows, 0] = cos * d[order, 0] + sin * d[order, 1]
        out[:rows, 1] = -sin * d[order, 0] + cos * d[order, 1]
        out[:rows, 2] = cos * v[order, 0] + sin * v[order, 1]
        out[:rows, 3] = -sin * v[order, 0] + cos * v[order, 1]
        out[:rows, 4] = self._moving_radii[order]
        return out.ravel()

    def _observation(self) -> NDArray[np.float64]:
        x = self._states[self._k]
        k = self._k
        ahead = self._refs[k : k + 1 + self.lookahead]  # current and the next lookahead
        cos, sin = np.cos(x[2]), np.sin(x[2])
        d = ahead[:, :2] - x[:2]
        rel = np.column_stack([cos * d[:, 0] + sin * d[:, 1], -sin * d[:, 0] + cos * d[:, 1]])
        rel_theta = wrap_angle(ahead[:, 2] - x[2])
        rel_all = np.column_stack([rel, rel_theta]).ravel()
        if not self.moving_observed:
            return np.concatenate([x, rel_all])
        return np.concatenate([x, rel_all, self._moving_observation(x)])

    def _record(self, k: int) -> None:
        """Store the errors, the collision and the clearance of the state of step ``k``.

        Each is what :class:`sim.Result` computes for that step (the same operations on the
        same numbers, one row at a time), so the sums in :meth:`_info` are its metrics.
        """
        sc = self.scenario
        x = self._states[k : k + 1]
        steps = np.array([k])
        if sc.moving_obstacles:
            self._clearances[k] = sc.clearance(x[:, :2], k=steps)[0]
        else:
            self._clearances[k] = sc.clearance(x[:, :2])[0]
        if k == 0:
            return
        ref, previous = self._refs[k : k + 1], self._refs[k - 1 : k]
        self._errors[0, k] = np.linalg.norm(x[:, :2] - ref[:, :2], axis=1)[0]
        self._errors[1, k] = np.abs(wrap_angle(x[:, 2] - ref[:, 2]))[0]
        self._errors[2, k] = np.linalg.norm(x[:, :2] - previous[:, :2], axis=1)[0]
        self._errors[3, k] = np.abs(wrap_angle(x[:, 2] - previous[:, 2]))[0]
        self._collided[k] = self._in_collision(x[:, :2], steps)[0]

    def _info(self) -> dict[str, Any]:
        k = self._k
        errors = self._errors[:, 1 : k + 1]
        return {
            "step": k,
            "error_trans": float(errors[0].sum()),
            "error_rot": float(errors[1].sum()),
            "course_error_trans": float(errors[2].sum()),
            "course_error_rot": float(errors[3].sum()),
            "collisions": int(np.count_nonzero(self._collided[1 : k + 1])),
            "min_clearance": float(self._clearances[1 : k + 1].min()) if k > 0 else float("inf"),
            "clearance": float(self._clearances[k]),
            "clipped": int(self._clipped),
            "state": self._states[k].copy(),
            "reference": self._refs[k].copy(),
            "cost": 0.0,
        }


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="sim.env:TrackingEnv", kwargs={"scenario": "course"})
