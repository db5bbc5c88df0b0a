"""The discretised error-state MDP: separable transitions and stage costs.

State ``(t, eth, ex, ey)`` on a :class:`~gpi.grid.Grid` (the state-axis order used
everywhere in :mod:`gpi`: a slice's values are an array of shape ``(n_theta, n_x, n_y)``
and state ``s = (k * n_x + i) * n_y + j`` is node ``(theta_k, x_i, y_j)``), control
``u = (v, w)`` on the grid's control product, control index ``a = iv * n_w + iw``. With
the shared model ``x' = x + dt [v cos th, v sin th, w] + noise`` the error
``e = (p - r_t, wrap(th - alpha_t))`` moves to the mean

    ex' = ex + dt v cos(eth + alpha_t) + rx_t - rx_{t+1}
    ey' = ey + dt v sin(eth + alpha_t) + ry_t - ry_{t+1}
    eth' = eth + dt w + alpha_t - alpha_{t+1}

so the displacement depends only on ``(t, eth, u)``, never on the position error, and the
diagonal Gaussian noise acts on each axis independently. The transition probability of
slice t and control (v, w) therefore separates exactly into three 1-D spreads,

    P[(k, i, j), (k', i', j')] = H[t, w][k, k'] X[t, k, v][i, i'] Y[t, k, v][j, j'],

the heading spread ``H[t, w]`` (n_theta x n_theta) and, per heading k, the position
spreads ``X[t, k, v]`` (n_x x n_x) and ``Y[t, k, v]`` (n_y x n_y). :class:`MDP` stores only
these small dense row-stochastic float32 matrices; the backups (:mod:`gpi.sweeps`) apply
them to the (theta, x, y) value array as batched products ``X (H V) Y^T``, and
:meth:`MDP.transition_matrix` materialises the sparse (N x N) matrix for tests and the
MDP-toolbox comparison. Each axis spreads its Gaussian onto the nodes with hat-basis
expectations (:mod:`gpi.spreading`).

Collisions: a grid node is *unsafe* when its position ``r_t + e`` has clearance below
``safety_margin``. Unsafe nodes pay ``collision_cost`` in their stage cost (a penalty), and
with ``forbid_unsafe`` the controls whose noise-free next position is unsafe are disallowed
(unless every control is, as from an unsafe node).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from gpi.grid import Grid
from gpi.spreading import hat_weights, periodic_hat_weights, truncate
from sim.geometry import grid_clearance
from sim.model import wrap_angle
from sim.scenario import Scenario
from sim.validation import (
    MAGNITUDE_LIMIT,
    check_instance,
    check_int,
    check_number,
    check_weight_matrix,
)

__all__ = [
    "BUILD_CHUNK_BYTES",
    "MAX_SOLVE_BYTES",
    "MDP",
    "Parameters",
    "SliceChunk",
    "build",
    "build_chunks",
    "check_scenario",
    "check_solve_size",
    "collision_penalty",
    "costs",
    "refuse_moving_obstacles",
    "slice_chunks",
    "solve_bytes",
    "spreads",
]

#: Bytes of float64 workspace per chunk of time slices built at once by :func:`build`
#: (the spreads' and the forbidden controls' intermediates); bounds the build's peak memory.
BUILD_CHUNK_BYTES = 16 * 2**20

#: The most bytes a solve may need by :func:`solve_bytes` (64 GiB), checked by
#: :func:`gpi.solve` and :func:`build` before anything is allocated. The benchmark's largest
#: grid, ``fine-u`` (41 x 41 x 48 errors, 11 x 21 controls, 100 slices), needs about 1.1 GB;
#: 2001 x 2001 x 24 on the course about 720 GiB.
MAX_SOLVE_BYTES = 64 * 2**30


def solve_bytes(grid: Grid, n_t: int, *, finite: bool = False) -> int:
    """An estimate of the peak bytes of the arrays a solve of ``n_t`` slices on ``grid``
    allocates in one process (the interpreter and libraries not counted).

    The sum of: the spreads, costs and forbidden controls of every slice (``finite``, the
    backward induction of :mod:`gpi.backward`: of one build chunk and the terminal slice
    only), the values and greedy controls twice (the solver's and the policy's) and the
    policy's padded values, and the larger of a backup's workspace (about
    ``4 * N * (2 n_controls + 2 n_w)`` bytes, N the states of a slice) and a build chunk's
    float64 workspace. Measured against tracemalloc's peak of a course solve: default
    grid 96 MB estimated, 82 MB allocated; ``fine`` (41 x 41 x 48) 659 / 608 MB;
    ``fine-u`` (41 x 41 x 48, 11 x 21 controls) 1144 / 1055 MB; a finite horizon
    (``crossing``, 300 steps, default grid) 71 / 52 MB. On the default grid a finite
    horizon needs about 171 kB a step, so :data:`MAX_SOLVE_BYTES` admits about 400,000.

    Raises
    ------
    TypeError
        If ``grid`` is not a :class:`Grid`.
    ValueError
        If ``n_t`` is not an int >= 1.
    """
    grid = check_instance("grid", grid, Grid, "a gpi.Grid")
    n_th, n_x, n_y = grid.slice_shape
    n_v, n_w, n_c = grid.n_v, grid.n_w, grid.n_controls
    n = grid.states_per_slice
    per_slice = (
        4 * (n_w * n_th * n_th + n_th * n_v * (n_x * n_x + n_y * n_y))  # the spreads
        + 4 * n  # state cost
        + n_v * n  # forbidden controls
        + n_x * n_y  # unsafe nodes
    )
    n_t = check_int("n_t", n_t, 1)
    chunk = _chunk_size(n_t, grid)
    stored = (chunk + 1) * per_slice if finite else n_t * per_slice
    kept = 2 * n_t * n * (4 + 2) + 4 * n_t * (n_th + 1) * n_x * n_y
    backup = 4 * n * (2 * n_c + 2 * n_w) + 16 * n
    return int(stored + kept + max(backup, chunk * _build_workspace(grid)))


def _grid_text(grid: Grid, n_t: int) -> str:
    return (
        f"grid {grid.n_x} x {grid.n_y} x {grid.n_theta} (n_x x n_y x n_theta) with "
        f"{grid.n_v} x {grid.n_w} controls and {n_t} time slices"
    )


def check_solve_size(grid: Grid, n_t: int, *, finite: bool = False, local: bool = True) -> int:
    """:func:`solve_bytes`, checked to be at most :data:`MAX_SOLVE_BYTES` and, for a solve
    in this process (``local``; not the Ray backend's actors, which may be on other
    machines), at most this machine's physical memory.

    Raises
    ------
    ValueError
        Naming ``grid``, its sizes, the slices, the estimate and the limit.
    MemoryError
        If the estimate exceeds the machine's memory: refused before anything is
        allocated (the kernel would otherwise kill the process mid-solve, with no
        message), naming the grid, the estimate and the memory.
    """
    need = solve_bytes(grid, n_t, finite=finite)
    if need > MAX_SOLVE_BYTES:
        raise ValueError(
            f"grid is too large: {_grid_text(grid, n_t)} needs about {need / 2**30:,.1f} GiB "
            f"to solve (gpi.mdp.solve_bytes), more than MAX_SOLVE_BYTES = "
            f"{MAX_SOLVE_BYTES / 2**30:.0f} GiB (gpi.mdp.MAX_SOLVE_BYTES); got {grid!r}"
        )
    memory = _physical_memory() if local else None
    if memory is not None and need > memory:
        raise _NamedMemoryError(
            f"out of memory solving on {_grid_text(grid, n_t)}: the solve needs about "
            f"{need / 2**30:,.2f} GiB (gpi.mdp.solve_bytes), more than this machine's "
            f"{memory / 2**30:,.2f} GiB of memory (refused before allocating); use a "
            "coarser grid"
        )
    return need


def _physical_memory() -> int | None:
    """The machine's physical memory in bytes (``os.sysconf``), None where unknown."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        return None


class _NamedMemoryError(MemoryError):
    """A MemoryError whose message already names the grid and the estimate."""


@contextlib.contextmanager
def memory_named(grid: Grid, n_t: int, *, finite: bool = False) -> Iterator[None]:
    """Re-raise a ``MemoryError`` inside as one naming the grid and :func:`solve_bytes`."""
    try:
        yield
    except _NamedMemoryError:
        raise
    except MemoryError as exc:
        need = solve_bytes(grid, n_t, finite=finite)
        raise _NamedMemoryError(
            f"out of memory solving on {_grid_text(grid, n_t)}: the solve needs about "
            f"{need / 2**30:,.2f} GiB (gpi.mdp.solve_bytes), more than this machine could "
            f"allocate ({exc}); use a coarser grid"
        ) from exc


@dataclass(frozen=True)
class Parameters:
    """Costs and modelling choices of the MDP (validated).

    The stage cost is ``l(e, u) = p~' Q p~ + q (1 - cos eth)^2 + u' R u``, plus
    ``collision_cost`` on unsafe nodes.

    Parameters
    ----------
    gamma : float
        Discount factor in (0, 1); default 0.95 (0.9 and 0.98 track alike).
    Q : 2 numbers (diagonal) or 2 x 2 matrix
        Position-error weight per m², symmetric PSD; default I (what the metrics score).
    q : float
        Heading-error weight, >= 0; default 0.1 (light: the position is what is scored).
    R : 2 numbers (diagonal) or 2 x 2 matrix
        Control weight on (v, w), symmetric PSD; default diag(0.01, 0.003), the CEC's.
    collision_cost : float
        Penalty, >= 0, in the stage cost of a node whose clearance is below :meth:`margin`;
        default 5 (higher repels the values a whole grid cell further).
    safety_margin : float
        Clearance in metres, >= 0: the least margin below which a position counts as
        unsafe; default 0.05 m (a floor for noise-free scenarios).
    safety_sigmas : float
        The margin in position-noise standard deviations, >= 0: a position is unsafe below
        :meth:`margin` ``= max(safety_margin, safety_sigmas * max(sigma_x, sigma_y))``;
        default 4.5 (0.18 m on the course: 3.25 collided in 3 of 2,000 course runs).
    collision_ramp : float
        Width in metres, >= 0, of a buffer beyond ``safety_margin`` over which the
        collision penalty falls linearly from ``collision_cost`` to 0; default 0 (a step
        at the margin; a ramp tracked worse). See :func:`collision_penalty`.
    forbid_unsafe : bool
        Disallow the controls whose noise-free next position is unsafe; default True.
    prob_tol : float
        Per-axis probabilities below this are dropped (each row renormalised), in
        [0, 0.01]; default 1e-6 (keeps the spreads banded and sparse).

    Notes
    -----
    How the defaults were chosen, and why the margin is 4.5 σ: ``docs/design/gpi-margins.md``.
    """

    gamma: float = 0.95
    Q: tuple = ((1.0, 0.0), (0.0, 1.0))
    q: float = 0.1
    R: tuple = ((0.01, 0.0), (0.0, 0.003))
    collision_cost: float = 5.0
    safety_margin: float = 0.05
    safety_sigmas: float = 4.5
    collision_ramp: float = 0.0
    forbid_unsafe: bool = True
    prob_tol: float = 1e-6

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        gamma = check_number("gamma", self.gamma, 0.0, 1.0, low_open=True, high_open=True)
        set_(self, "gamma", gamma)
        # tuples, so that the frozen dataclass stays hashable
        for name in ("Q", "R"):
            matrix = check_weight_matrix(name, getattr(self, name), definite=False)
            set_(self, name, tuple(tuple(float(v) for v in row) for row in matrix))
        for name in ("q", "collision_cost", "safety_margin", "safety_sigmas", "collision_ramp"):
            value = check_number(name, getattr(self, name), 0.0, limit=MAGNITUDE_LIMIT)
            set_(self, name, value)
        if not isinstance(self.forbid_unsafe, (bool, np.bool_)):
            raise ValueError(f"forbid_unsafe must be a bool, got {self.forbid_unsafe!r}")
        set_(self, "forbid_unsafe", bool(self.forbid_unsafe))
        set_(self, "prob_tol", check_number("prob_tol", self.prob_tol, 0.0, 0.01))

    def margin(self, noise_std) -> float:
        """The clearance in metres below which a position is unsafe, for this noise."""
        sigma = max(float(noise_std[0]), float(noise_std[1]))
        return max(self.safety_margin, self.safety_sigmas * sigma)

    def to_dict(self) -> dict:
        """The fields as a JSON-serialisable dict."""
        out = asdict(self)
        out["Q"] = [list(r) for r in self.Q]
        out["R"] = [list(r) for r in self.R]
        return out


@dataclass(eq=False)
class MDP:
    """The discretised error MDP of a scenario on a grid.

    Attributes
    ----------
    grid : Grid
    params : Parameters
    fingerprint : str
        The scenario's :meth:`~sim.Scenario.fingerprint`.
    n_t : int
        Number of time slices (the reference's period).
    x_nodes, y_nodes, theta_nodes : ndarray
        The axes of the error state.
    v_values, w_values : ndarray
        The speeds and turn rates; control ``a = iv * n_w + iw`` is
        ``(v_values[iv], w_values[iw])``.
    references : ndarray, shape (n_t + 1, 3)
        ``r_0 .. r_{n_t}`` (the last equals the first for a periodic reference).
    heading_spread : ndarray of float32, shape (n_t, n_w, n_theta, n_theta)
        ``H[t, w][k, k']``, the probability of next heading node k' from node k.
    x_spread : ndarray of float32, shape (n_t, n_theta, n_v, n_x, n_x)
        ``X[t, k, v][i, i']``, the probability of next x node i' from node i at heading k.
    y_spread_t : ndarray of float32, shape (n_t, n_theta, n_v, n_y, n_y)
        The transposes of ``Y[t, k, v][j, j']``, the same for y: ``y_spread_t[t, k, v, j', j]``
        (stored transposed because the backups multiply by ``Y^T``).
    state_cost : ndarray of float32, shape (n_t, N)
        ``p~' Q p~ + q (1 - cos eth)^2`` plus the collision penalty, per node.
    control_cost : ndarray of float32, shape (n_v, n_w)
        ``u' R u`` per control.
    forbidden : ndarray of bool, shape (n_t, n_v, N), or None
        Whether speed ``v`` is disallowed at a node (its noise-free next position is
        unsafe); the turn rate does not move the position within one step.
    unsafe : ndarray of bool, shape (n_t, n_x, n_y)
        Whether a node's position ``r_t + (ex, ey)`` has clearance below the margin.
    build_time : float
        Seconds spent in :func:`build`.
    """

    grid: Grid
    params: Parameters
    fingerprint: str
    n_t: int
    dt: float
    x_nodes: NDArray[np.float64]
    y_nodes: NDArray[np.float64]
    theta_nodes: NDArray[np.float64]
    v_values: NDArray[np.float64]
    w_values: NDArray[np.float64]
    references: NDArray[np.float64]
    heading_spread: NDArray[np.float32]
    x_spread: NDArray[np.float32]
    y_spread_t: NDArray[np.float32]
    state_cost: NDArray[np.float32]
    control_cost: NDArray[np.float32]
    forbidden: NDArray[np.bool_] | None
    unsafe: NDArray[np.bool_]
    build_time: float = 0.0

    @property
    def states_per_slice(self) -> int:
        """N, the error states of one time slice."""
        return self.grid.states_per_slice

    @property
    def n_states(self) -> int:
        """Total number of states ``n_t * N``."""
        return self.n_t * self.states_per_slice

    @property
    def n_controls(self) -> int:
        """Number of controls ``n_v * n_w``."""
        return self.grid.n_controls

    @property
    def controls(self) -> NDArray[np.float64]:
        """All controls, shape (n_v * n_w, 2), control ``a = iv * n_w + iw``."""
        v, w = np.meshgrid(self.v_values, self.w_values, indexing="ij")
        return np.stack([v.ravel(), w.ravel()], axis=-1)

    @property
    def nnz(self) -> int:
        """Non-zero probabilities of the three spreads."""
        return sum(
            int(np.count_nonzero(a)) for a in (self.heading_spread, self.x_spread, self.y_spread_t)
        )

    @property
    def nbytes(self) -> int:
        """Bytes held by the spreads, the costs and the forbidden controls."""
        arrays = [self.heading_spread, self.x_spread, self.y_spread_t]
        arrays += [self.state_cost, self.control_cost, self.unsafe]
        if self.forbidden is not None:
            arrays.append(self.forbidden)
        return sum(a.nbytes for a in arrays)

    def _check_index(self, t: int, control: int) -> tuple[int, int]:
        if not (0 <= t < self.n_t):
            raise ValueError(f"t must be in [0, {self.n_t}), got {t!r}")
        if not (0 <= control < self.n_controls):
            raise ValueError(f"control must be in [0, {self.n_controls}), got {control!r}")
        return divmod(int(control), self.grid.n_w)

    def transition_factors(self, t: int, control: int) -> tuple[sp.csr_array, sp.csr_array]:
        """Two sparse factors of slice ``t`` and control index ``control`` (materialised).

        Returns
        -------
        position : csr_array, shape (N, N)
            ``D[t, v]``, block-diagonal over the heading k with blocks
            ``kron(X[t, k, v], Y[t, k, v])``.
        heading : csr_array, shape (N, N)
            ``kron(H[t, w], I_xy)``.

        Their product is :meth:`transition_matrix`.
        """
        iv, iw = self._check_index(t, control)
        x, y_t = self.x_spread[t, :, iv], self.y_spread_t[t, :, iv]
        blocks = [sp.kron(sp.csr_array(x[k]), sp.csr_array(y_t[k].T)) for k in range(len(x))]
        position = sp.block_diag(blocks, format="csr")
        eye = sp.identity(self.grid.n_x * self.grid.n_y, dtype=np.float32, format="csr")
        heading = sp.kron(sp.csr_array(self.heading_spread[t, iw]), eye, format="csr")
        return sp.csr_array(position), sp.csr_array(heading)

    def transition_matrix(self, t: int, control: int) -> sp.csr_array:
        """The full (N x N) transition matrix from slice ``t`` to slice ``t + 1 mod n_t``.

        Row ``s = (k * n_x + i) * n_y + j`` is the distribution of the next error state
        from node ``(theta_k, x_i, y_j)`` under control index ``control``. Materialised
        from the spreads, for tests and toolboxes; the solvers never build it.
        """
        position, heading = self.transition_factors(t, control)
        return sp.csr_array(position @ heading)

    def full_transitions(self) -> list[sp.csr_array]:
        """Transition matrices over all ``n_t * N`` states, one per control (for toolboxes).

        State ``t * N + s``; the rows of slice t lead to slice ``t + 1 mod n_t``. Only for
        small grids: this materialises every product.
        """
        n = self.states_per_slice
        out = []
        for a in range(self.n_controls):
            blocks = [self.transition_matrix(t, a).tocoo() for t in range(self.n_t)]
            rows = np.concatenate([b.row + t * n for t, b in enumerate(blocks)])
            cols = np.concatenate([b.col + ((t + 1) % self.n_t) * n for t, b in enumerate(blocks)])
            data = np.concatenate([b.data for b in blocks]).astype(np.float64)
            out.append(sp.csr_array((data, (rows, cols)), shape=(self.n_states, self.n_states)))
        return out

    def full_nnz(self) -> int:
        """Stored probabilities of :meth:`full_transitions`, counted without building them."""
        h = np.count_nonzero(self.heading_spread, axis=-1).astype(np.int64)  # (t, w, k)
        x = np.count_nonzero(self.x_spread, axis=-1).sum(axis=-1, dtype=np.int64)  # (t, k, v)
        y = np.count_nonzero(self.y_spread_t, axis=-2).sum(axis=-1, dtype=np.int64)
        return int(np.einsum("twk,tkv,tkv->", h, x, y))

    def stage_costs(self) -> NDArray[np.float64]:
        """Stage cost of every (state, control), shape (n_t * N, n_controls).

        Forbidden pairs get ``+inf``.
        """
        cost = self.state_cost.astype(np.float64).reshape(-1, 1) + self.control_cost.reshape(1, -1)
        if self.forbidden is not None:
            n_w = self.grid.n_w
            mask = np.repeat(self.forbidden.transpose(0, 2, 1), n_w, axis=2)
            cost = np.where(mask.reshape(cost.shape), np.inf, cost)
        return cost


def collision_penalty(clearance: NDArray, params: Parameters, margin: float) -> NDArray[np.float64]:
    """The collision part of the stage cost at positions of the given clearance.

    ``collision_cost`` below ``margin`` (:meth:`Parameters.margin`), falling linearly to 0
    over the next ``collision_ramp`` metres, 0 beyond.
    """
    d = np.asarray(clearance, dtype=float)
    if params.collision_ramp > 0:
        fraction = np.clip((margin + params.collision_ramp - d) / params.collision_ramp, 0.0, 1.0)
    else:
        fraction = (d < margin).astype(float)
    return params.collision_cost * fraction


def _quadratic(m: tuple, a: NDArray, b: NDArray) -> NDArray:
    return m[0][0] * a * a + (m[0][1] + m[1][0]) * a * b + m[1][1] * b * b


def refuse_moving_obstacles(scenario: Scenario, what: str = "the cyclic MDP") -> None:
    """Refuse a scenario with moving obstacles where only a time-invariant one is solved.

    The cyclic MDP of a periodic reference (:func:`build`, the Ray backend) repeats one
    period; moving obstacles do not, so a scenario with them is solved by finite-horizon
    backward induction over the run's steps instead (``gpi.solve`` does so by itself).

    Raises
    ------
    ValueError
        Naming the scenario, the number of moving obstacles and what to use.
    """
    moving = getattr(scenario, "moving_obstacles", ())
    if moving:
        raise ValueError(
            f"scenario {scenario.name!r} has {len(moving)} moving obstacles, which {what} "
            "cannot hold (it repeats one period); gpi.solve solves it by finite-horizon "
            "backward induction over the run's steps (backend='numpy')"
        )


def check_scenario(scenario: Scenario) -> int:
    """The period of ``scenario``'s reference, checking that gpi can discretise it.

    Raises
    ------
    TypeError
        If ``scenario`` is not a :class:`sim.Scenario`.
    ValueError
        If its reference is not periodic.
    """
    check_instance("scenario", scenario, Scenario, "a sim.Scenario")
    refuse_moving_obstacles(scenario)
    if scenario.period is None:
        raise ValueError("scenario.reference must be periodic (period not None) for gpi")
    return int(scenario.period)


def spreads(
    scenario: Scenario,
    grid: Grid,
    params: Parameters,
    refs: NDArray[np.float64],
    headings: slice = slice(None),
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
    """The heading and position spreads of the slices from ``refs[:-1]`` to ``refs[1:]``.

    Parameters
    ----------
    refs : ndarray, shape (n + 1, 3)
        The references ``r_t .. r_{t+n}`` of n consecutive slices and the next one.
    headings : slice
        The heading nodes k (rows) of the position spreads, all by default (n_k of them).
        The heading spread always has all rows (a backup of any range mixes over all of
        them, :class:`gpi.sweeps.SliceData`), computed as for the whole slice.

    Returns
    -------
    heading : (n, n_w, n_theta, n_theta) float32
    x : (n, n_k, n_v, n_x, n_x) float32
    y : (n, n_k, n_v, n_y, n_y) float32
        See :class:`MDP`; each row holds the hat expectations of one axis, entries below
        ``params.prob_tol`` dropped and the row renormalised.
    """
    dt = scenario.dt
    sx, sy, sth = scenario.noise_std
    xn, yn, thn = grid.x_nodes, grid.y_nodes, grid.theta_nodes
    rows = thn[headings]
    v, w = grid.control_values(scenario.v_range, scenario.w_range)
    r0, r1 = refs[:-1], refs[1:]
    tol = params.prob_tol

    # heading spread, rows (t, w, k) for every heading k
    turn = wrap_angle(r0[:, 2] - r1[:, 2])[:, None, None]
    mean_th = thn[None, None, :] + dt * w[None, :, None] + turn
    heading = truncate(periodic_hat_weights(mean_th, thn, sth), tol)

    # position spreads: the mean displacement of (t, k, v), the same from every node
    angle = rows[None, :] + r0[:, 2, None]  # (n, n_k)
    step = dt * v[None, None, :]
    dx = step * np.cos(angle)[..., None] + (r0[:, 0] - r1[:, 0])[:, None, None]  # (n, n_th, n_v)
    dy = step * np.sin(angle)[..., None] + (r0[:, 1] - r1[:, 1])[:, None, None]
    x = truncate(hat_weights(dx[..., None] + xn, xn, sx), tol)
    y = truncate(hat_weights(dy[..., None] + yn, yn, sy), tol)
    return heading, x, y


def _build_workspace(grid: Grid) -> int:
    """Bytes of float64 build workspace per time slice."""
    n_th, n_x, n_y = grid.slice_shape
    return 8 * n_th * grid.n_v * (n_x * n_x + n_y * n_y + 4 * n_x * n_y)


def _chunk_size(n_t: int, grid: Grid) -> int:
    """Time slices per chunk of :func:`slice_chunks`."""
    return max(1, min(n_t, BUILD_CHUNK_BYTES // _build_workspace(grid)))


def slice_chunks(n_t: int, grid: Grid) -> list[tuple[int, int]]:
    """Ranges of time slices built together, each within :data:`BUILD_CHUNK_BYTES`."""
    size = _chunk_size(n_t, grid)
    return [(a, min(a + size, n_t)) for a in range(0, n_t, size)]


@dataclass(eq=False)
class SliceChunk:
    """The spreads and costs of the consecutive slices ``start .. stop - 1`` (see :class:`MDP`
    for the arrays' meaning; ``n = stop - start``, ``n_k`` the headings asked for; the
    heading spread has every heading's row whatever was asked, see :func:`spreads`).

    ``y_spread_t`` is a transposed view of the y spreads (not contiguous).
    """

    start: int
    stop: int
    heading_spread: NDArray[np.float32]  # (n, n_w, n_theta, n_theta): all rows
    x_spread: NDArray[np.float32]  # (n, n_k, n_v, n_x, n_x)
    y_spread_t: NDArray[np.float32]  # (n, n_k, n_v, n_y, n_y)
    state_cost: NDArray[np.float32]  # (n, n_k * n_x * n_y)
    control_cost: NDArray[np.float32]  # (n_v, n_w)
    forbidden: NDArray[np.bool_] | None  # (n, n_v, n_k * n_x * n_y)
    unsafe: NDArray[np.bool_]  # (n, n_x, n_y)


def build_chunks(
    scenario: Scenario,
    grid: Grid,
    params: Parameters,
    refs: NDArray[np.float64],
    headings: slice = slice(None),
    chunks: list[tuple[int, int]] | None = None,
    step_offset: int = 0,
):
    """The one build path: yield the :class:`SliceChunk` s of the slices from ``refs[:-1]``
    to ``refs[1:]``, chunk by chunk (:func:`slice_chunks`, or the given ``chunks`` in their
    order), so a caller holds one chunk's spreads at a time. Used by :func:`build`, the Ray
    actors (:mod:`gpi.distributed`) and the finite-horizon solve (:mod:`gpi.backward`).
    Slice i is step ``i + step_offset`` of the run (where moving obstacles are then).
    """
    for a, b in slice_chunks(len(refs) - 1, grid) if chunks is None else chunks:
        heading, x, y = spreads(scenario, grid, params, refs[a : b + 1], headings)
        state_cost, control_cost, forbidden, unsafe = costs(
            scenario,
            grid,
            params,
            refs[a:b],
            headings,
            steps=np.arange(a + step_offset, b + step_offset),
        )
        yield SliceChunk(
            a, b, heading, x, y.swapaxes(-1, -2), state_cost, control_cost, forbidden, unsafe
        )


def build(
    scenario: Scenario,
    grid: Grid | None = None,
    params: Parameters | None = None,
    **kwargs,
) -> MDP:
    """Discretise ``scenario`` on ``grid`` into an :class:`MDP`.

    Parameters
    ----------
    scenario : Scenario
        Must have a periodic reference; its period is the number of time slices.
    grid : Grid, optional
        :meth:`Grid.default` if omitted.
    params : Parameters, optional
        Costs and modelling choices; or give its fields as keyword arguments
        (``gamma=0.9, collision_cost=50``).

    Returns
    -------
    MDP

    Raises
    ------
    ValueError
        For a non-periodic reference or bad parameters (naming them), or a grid whose
        solve would need more than :data:`MAX_SOLVE_BYTES` (:func:`check_solve_size`).
    TypeError
        For a scenario that is not a :class:`sim.Scenario` or a grid that is not a
        :class:`Grid`.
    MemoryError
        If the machine cannot allocate the MDP; the message names the grid and
        :func:`solve_bytes`.
    """
    t0 = time.perf_counter()
    n_t = check_scenario(scenario)
    grid = Grid.default() if grid is None else grid
    check_instance("grid", grid, Grid, "a gpi.Grid")
    if params is None:
        params = Parameters(**kwargs)
    elif kwargs:
        raise ValueError(f"give either params or keyword parameters, got both: {sorted(kwargs)}")
    check_solve_size(grid, n_t)
    with memory_named(grid, n_t):
        return _build(scenario, grid, params, n_t, t0)


def _build(scenario: Scenario, grid: Grid, params: Parameters, n_t: int, t0: float) -> MDP:
    """The arrays of :func:`build`, its arguments checked."""
    refs = scenario.references(np.arange(n_t + 1))

    n_th, n_x, n_y = grid.slice_shape
    n = grid.states_per_slice
    heading = np.empty((n_t, grid.n_w, n_th, n_th), np.float32)
    x = np.empty((n_t, n_th, grid.n_v, n_x, n_x), np.float32)
    y_t = np.empty((n_t, n_th, grid.n_v, n_y, n_y), np.float32)
    state_cost = np.empty((n_t, n), np.float32)
    unsafe = np.empty((n_t, n_x, n_y), bool)
    forbidden = np.empty((n_t, grid.n_v, n), bool) if params.forbid_unsafe else None
    control_cost = None
    for chunk in build_chunks(scenario, grid, params, refs):
        a, b = chunk.start, chunk.stop
        heading[a:b], x[a:b], y_t[a:b] = chunk.heading_spread, chunk.x_spread, chunk.y_spread_t
        state_cost[a:b], unsafe[a:b] = chunk.state_cost, chunk.unsafe
        control_cost = chunk.control_cost
        if forbidden is not None:
            forbidden[a:b] = chunk.forbidden
    v, w = grid.control_values(scenario.v_range, scenario.w_range)
    return MDP(
        grid=grid,
        params=params,
        fingerprint=scenario.fingerprint(),
        n_t=n_t,
        dt=scenario.dt,
        x_nodes=grid.x_nodes,
        y_nodes=grid.y_nodes,
        theta_nodes=grid.theta_nodes,
        v_values=v,
        w_values=w,
        references=refs,
        heading_spread=heading,
        x_spread=x,
        y_spread_t=y_t,
        state_cost=state_cost,
        control_cost=control_cost,
        forbidden=forbidden,
        unsafe=unsafe,
        build_time=time.perf_counter() - t0,
    )


def costs(
    scenario: Scenario,
    grid: Grid,
    params: Parameters,
    refs: NDArray[np.float64],
    headings: slice = slice(None),
    steps: NDArray[np.int64] | None = None,
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_] | None, NDArray[np.bool_]]:
    """Stage costs, the forbidden speeds and the unsafe nodes for the slices of ``refs``.

    ``headings`` selects the heading nodes k (all by default, n_k of them); a state of the
    result is ``(k, i, j)`` over those. ``steps`` (n,): the run's step of each slice, where
    the moving obstacles are taken (the nodes of slice t against the discs at its step, the
    forbidden speeds' next positions against them at the step after); unused without
    moving obstacles.

    Returns
    -------
    state_cost : (n, n_k * n_x * n_y) float32
    control_cost : (n_v, n_w) float32
    forbidden : (n, n_v, n_k * n_x * n_y) bool, or None without ``forbid_unsafe``
    unsafe : (n, n_x, n_y) bool
    """
    n = len(refs)
    xn, yn, thn = grid.x_nodes, grid.y_nodes, grid.theta_nodes[headings]
    v, w = grid.control_values(scenario.v_range, scenario.w_range)
    ex, ey = np.meshgrid(xn, yn, indexing="ij")
    pos_cost = _quadratic(params.Q, ex, ey)  # (n_x, n_y)
    head_cost = params.q * (1.0 - np.cos(thn)) ** 2  # (n_th,)
    px = refs[:, 0, None, None] + ex
    py = refs[:, 1, None, None] + ey
    moving = bool(scenario.moving_obstacles)
    if moving:
        if steps is None or len(steps) != n:
            raise ValueError(f"steps must give the step of each of the {n} slices, got {steps!r}")
        steps = np.asarray(steps, dtype=np.int64)
        node_clearance = scenario.clearance(np.stack([px, py], axis=-1), k=steps[:, None, None])
    else:
        node_clearance = scenario.clearance(np.stack([px, py], axis=-1))
    margin = params.margin(scenario.noise_std)
    unsafe = node_clearance < margin
    state = (
        head_cost[None, :, None, None]
        + pos_cost[None, None]
        + collision_penalty(node_clearance, params, margin)[:, None]
    )
    state_cost = state.reshape(n, -1).astype(np.float32)
    vv, ww = np.meshgrid(v, w, indexing="ij")
    control_cost = _quadratic(params.R, vv, ww).astype(np.float32)

    forbidden = None
    if params.forbid_unsafe:
        angle = thn[None, :] + refs[:, 2, None]  # (n, n_th)
        step_x = scenario.dt * v[None, :, None] * np.cos(angle)[:, None, :]  # (n, n_v, n_th)
        step_y = scenario.dt * v[None, :, None] * np.sin(angle)[:, None, :]
        nx = refs[:, 0, None, None, None] + xn + step_x[..., None]  # (n, n_v, n_th, n_x)
        ny = refs[:, 1, None, None, None] + yn + step_y[..., None]
        if moving:  # each slice's next positions against the discs at its next step
            discs = scenario.obstacles_at(steps + 1)
            bad = np.stack(
                [grid_clearance(nx[i], ny[i], scenario.bounds, discs[i]) for i in range(n)]
            )
            bad = bad < margin
        else:
            bad = grid_clearance(nx, ny, scenario.bounds, scenario.obstacles) < margin
        bad = bad.reshape(n, v.size, -1)
        bad &= ~bad.all(axis=1, keepdims=True)
        forbidden = bad
    return state_cost, control_cost, forbidden, unsafe
