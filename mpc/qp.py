"""The tracking QP of one sequential-QP iteration, assembled on a fixed sparsity pattern.

The unicycle is linearised about a nominal trajectory (x̄_t, ū_t), t = 0 ... N, and the
receding-horizon problem becomes the convex QP, in OSQP's form,

    minimise    ½ zᵀ P z + cᵀ z
    subject to  lower <= A z <= upper

over ``z = [u_0 ... u_{N-1}, x_1 ... x_N, s_1 ... s_N]`` (controls, predicted states and
one constraint slack per prediction step; x_0 is the measured state and not a variable).
:class:`TrackingQP` stores P, A and the vectors as ``P``, ``A``, ``linear_cost`` (c, OSQP's
``q``), ``lower`` and ``upper`` (OSQP's ``l`` and ``u``), so that q stays the heading
weight (``q_heading``) and u a control.

Cost (weights ``w_t = γ^(t-1)`` on x_t, ``terminal`` times that on x_N, ``γ^t`` on u_t)::

    Σ_t w_t [(p_t − r_t)ᵀ Q (p_t − r_t) + q_heading (θ_t − α_t)²] + Σ_t γ^t u_tᵀ R u_t
        + Σ_t (ρ s_t + ½ μ s_t²)

with the reference heading α_t unwrapped along the horizon, starting within π of the
measured heading (see :func:`unwrap_headings`).

Constraints, rows in this order (each block is indexed by the prediction step):

* dynamics (3N, equalities): ``x_{t+1} = A_t x_t + B_t u_t + c_t``;
* inputs (2N, hard): ``v_min <= v_t <= v_max``, ``ω_min <= ω_t <= ω_max``;
* slacks (N): ``s_t >= 0``;
* obstacles (N·n_obs): ``n_tjᵀ p_t + s_t >= n_tjᵀ c_j + r_j + m_t``, with ``n_tj`` the unit
  normal from obstacle j's centre to the nominal position p̄_t — the tangent half-space,
  which contains no point of the disc, so satisfying it is safe whatever the nominal; a
  moving obstacle has one row per step too, its centre c_j the one at that predicted step
  (:meth:`TrackingQP.set_obstacles`; the pattern does not change, the values do);
* box (4N): ``xmin + m_t <= px_t + s_t``, ``px_t − s_t <= xmax − m_t``, same for y.

This layout is defined once, by :class:`QPLayout` (``TrackingQP.layout``): its
``variables`` (a :class:`VariableLayout`: ``controls``, ``states``, ``slacks``) and its
``rows`` (a :class:`RowLayout`: ``dynamics``, ``inputs``, ``slacks``, ``obstacles``,
``box``) are :class:`Block` s, each with its ``slice``, its per-step ``width`` and views
and indices by step. The assembly, :meth:`TrackingQP.pack` and :meth:`TrackingQP.unpack`,
the warm-start shift (:meth:`QPLayout.shift_indices`: every block's step t taken from step
t + shift, the last repeated) and every backend read positions from it by name.

Only the values of A change from step to step (the linearisation and the normals), on a
pattern fixed at construction; P is constant. :class:`TrackingQP` keeps, for every stored
entry of A's CSC data, the index of the quantity it comes from, so an update is one
vectorised gather.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from mpc.layout import QPLayout
from mpc.linearize import (
    HULL_PAIR_REACH,
    SceneGaps,
    gap_margins,
    guided_normals,
    halfspace_offsets,
    halfspaces,
    hull_normals,
    linearize,
    obstacle_pairs,
    scene_gaps,
)
from sim.geometry import distances

__all__ = ["TrackingQP"]

#: f(nominal positions (N, 2), reference positions (N, 2)) -> the positions (N, 2) the
#: tracking cost pulls at (:attr:`TrackingQP.position_targets`)
TargetsFunction = Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]


class TrackingQP:
    """The QP of one SQP iteration, its matrices and vectors stored for OSQP, updated in place.

    The slack of step t enters the QP scaled, as the variable ``σ_t = ρ s_t``: its linear
    cost is then 1 instead of ρ, which keeps OSQP's cost scaling (driven by ‖c‖∞) from
    shrinking the tracking cost by ρ — with unscaled slacks and ρ = 1000, OSQP needs
    about four times more iterations. :meth:`unpack` and :meth:`pack` convert back.

    Parameters
    ----------
    horizon : int
        N, the number of predicted steps.
    dt : float
        Time step.
    obstacles : array_like, shape (n, 3)
        Circles (x, y, radius): every disc that gets rows (moving ones where they are at
        the start; :meth:`set_obstacles` moves them).
    bounds : (xmin, xmax, ymin, ymax)
        Box for the positions.
    v_range, w_range : (low, high)
        Hard input bounds.
    Q : ndarray, shape (2, 2)
        Position weight (symmetric positive definite).
    q_heading : float
        Heading weight (``CECSettings.q``).
    R : ndarray, shape (2, 2)
        Control weight (symmetric positive definite).
    gamma : float
        Discount.
    terminal : float
        Multiplier of the state weight at the last step.
    margins : array_like, shape (N,)
        Back-off m_t of the obstacle and box rows (see :func:`noise_margins`).
    slack_penalty : float
        ρ, the linear (exact-penalty) weight of the slacks.
    slack_quadratic : float
        μ, a quadratic slack weight (½ μ s²) that also keeps P positive definite.
    first_step_penalty : float
        Multiplier of ρ and μ for the first predicted step's slack.
    linearization_speed : float
        The heading column of A_t (t >= 1) is taken at speed max(v̄_t, this), so a plan
        that stops still sees that turning and then driving moves it sideways. The
        first step's prediction x_1 is exact whatever this is (x_0 is data).
    halfspace_guide : bool
        Steps 2 ... N take :func:`mpc.linearize.guided_normals` (``CECSettings``'s
        ``halfspace_guide``); False: the nominal's normals.
    guide_reach : float or None
        The guide's largest lead over the nominal along the obstacle (m); None: no limit.
    gap_hull : bool
        Steps 2 ... N take :func:`mpc.linearize.hull_normals` for pairs of obstacles whose
        back-offs close the gap between them (``CECSettings``'s ``gap_hull``).
    gap_backoff : bool
        Steps 2 ... N take the back-offs of :func:`mpc.linearize.gap_margins` in the gaps
        that m_1 leaves open but m_t closes (``CECSettings``'s ``gap_backoff``).
    n_static : int or None
        The first ``n_static`` discs of ``obstacles`` are static, the others move (their
        places at each step come from :meth:`set_obstacles`). None: all are static.
    screen_distance : float or None
        A moving disc whose edge stays farther than this (m) beyond the back-off m_t
        from the nominal position p̄_t at every step t, and beyond m_1 + max|v| dt from
        x_0 at step 1 (so that no first step comes within m_1 of it), is screened out
        of the QP: its rows are relaxed (lower bound −∞) and its half-spaces not
        computed, until a nominal comes within this distance again (``CECSettings``'s
        ``moving_screen``). None (default): every disc keeps its rows.

    Attributes
    ----------
    layout : QPLayout
        Where the variable blocks and the row blocks sit (the one definition).
    P : scipy.sparse.csc_matrix
        Upper triangle of the Hessian (OSQP's convention); ``P_full`` is the symmetric one.
    linear_cost : ndarray, shape (n_variables,)
        c, the linear cost (OSQP's ``q``), updated in place by :meth:`update`.
    A : scipy.sparse.csc_matrix
        The constraint matrix; ``A.data`` is updated in place by :meth:`update`.
    lower, upper : ndarray, shape (n_rows,)
        The row bounds ``lower <= A z <= upper`` (OSQP's ``l`` and ``u``; ±inf where a
        side is open), updated in place by :meth:`update` and :meth:`set_margins`.
    screened : list of int
        The discs (indices into ``obstacles``) screened out of the last update's QP:
        their rows' lower bounds are −∞, their ``normals`` and ``offsets`` not current.
    """

    def __init__(
        self,
        horizon: int,
        dt: float,
        obstacles: ArrayLike,
        bounds: tuple[float, float, float, float],
        v_range: tuple[float, float],
        w_range: tuple[float, float],
        Q: NDArray[np.float64],
        q_heading: float,
        R: NDArray[np.float64],
        gamma: float,
        terminal: float,
        margins: ArrayLike,
        slack_penalty: float = 1e3,
        slack_quadratic: float = 1.0,
        linearization_speed: float = 0.0,
        first_step_penalty: float = 1.0,
        halfspace_guide: bool = False,
        guide_reach: float | None = None,
        gap_hull: bool = False,
        gap_backoff: bool = False,
        n_static: int | None = None,
        screen_distance: float | None = None,
    ) -> None:
        N = int(horizon)
        self.horizon = N
        self.dt = float(dt)
        self.obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 3)
        n_o = len(self.obstacles)
        self.n_obstacles = n_o
        self.bounds = tuple(float(b) for b in bounds)
        self.v_range = tuple(float(b) for b in v_range)
        self.w_range = tuple(float(b) for b in w_range)
        self.Q = np.asarray(Q, dtype=float)
        self.q_heading = float(q_heading)
        self.R = np.asarray(R, dtype=float)
        self.gamma = float(gamma)
        self.terminal = float(terminal)
        self.margins = np.asarray(margins, dtype=float).reshape(N)
        self.slack_penalty = float(slack_penalty)
        self.slack_quadratic = float(slack_quadratic)
        self.linearization_speed = float(linearization_speed)
        self.first_step_penalty = float(first_step_penalty)
        self._set_static_geometry(halfspace_guide, guide_reach, gap_hull, gap_backoff)
        self._set_screening(n_static, screen_distance)
        # per-step penalties: the first step's (the only one not re-planned) is heavier
        rho = np.full(N, self.slack_penalty)
        rho[0] *= self.first_step_penalty
        self.slack_weights = rho
        self.layout = QPLayout.for_horizon(N, n_o)
        self._assemble_constraints()
        #: where :func:`halfspaces` writes the tangents (normals, offsets, distances)
        self._tangent_buffers = (
            self._src_normals.reshape(N, n_o, 2),
            np.zeros((N, n_o)),
            np.zeros((N, n_o)),
        )
        self._assemble_cost()
        self._assemble_bounds()

        self._shifts: dict[int, tuple[NDArray[np.intp], NDArray[np.intp]]] = {}

        # The data of the last update (read by the cvxpy backend and the tests).
        self.x0 = np.zeros(3)
        self.nominal_states = np.zeros((N + 1, 3))
        self.nominal_controls = np.zeros((N, 2))
        self.references = np.zeros((N, 3))
        #: the positions the tracking cost pulls at, (N, 2): the references' unless
        #: ``position_targets`` replaced some at the last update
        self.targets = self.references[:, :2]
        #: None, or f(nominal positions (N, 2), reference positions (N, 2)) -> the
        #: positions the tracking cost pulls at (N, 2), called at every update (the CEC's
        #: path field, :meth:`mpc.field.PathField.targets`)
        self.position_targets: TargetsFunction | None = None
        self.normals = np.zeros((N, n_o, 2))
        self.offsets = np.zeros((N, n_o))
        #: the discs of each predicted step (N, n, 3) when they move, else None (static)
        self.step_obstacles: NDArray[np.float64] | None = None

    def _set_static_geometry(
        self,
        halfspace_guide: bool,
        guide_reach: float | None,
        gap_hull: bool,
        gap_backoff: bool,
    ) -> None:
        """The attributes of the guide, the hull and the gap cap (see the class's
        parameters), with what they compute once from the static discs."""
        self.halfspace_guide = bool(halfspace_guide)
        self.guide_reach = None if guide_reach is None else float(guide_reach)
        self.gap_hull = bool(gap_hull)
        self.gap_backoff = bool(gap_backoff)
        #: False when the caller knows the guide cannot apply to the next updates (no
        #: reference of steps 2 ... N inside a back-off disc): it is skipped
        self.guide_applies = True
        #: the static discs' pair geometry of the hull, computed once
        reach = HULL_PAIR_REACH * float(self.margins[0])
        self._pairs = obstacle_pairs(self.obstacles, reach) if self.gap_hull else None
        #: the static scene's gaps that the back-offs can close (None: not capped)
        self._gaps = None
        if self.gap_backoff:
            gaps = scene_gaps(self.obstacles, self.bounds)
            self._gaps = SceneGaps(*(field[gaps.width > 0.0] for field in gaps))
        #: whether the box rows' bounds hold capped back-offs (rewritten at the next update)
        self._box_capped = False

    def _set_screening(self, n_static: int | None, screen_distance: float | None) -> None:
        """The attributes :meth:`screen` reads (see the class's parameters)."""
        self.n_static = self.n_obstacles if n_static is None else int(n_static)
        self.screen_distance = None if screen_distance is None else float(screen_distance)
        self.screened: list[int] = []
        #: the next update's :meth:`screen`, when the caller has just judged its nominal
        self._screened_next: list[int] | None = None
        self._moving_rows: list = []
        #: the farthest a first step goes (m): max|v| dt
        self._step_reach = max(abs(self.v_range[0]), abs(self.v_range[1])) * self.dt

    def reuse_screen(self, screened: list[int]) -> None:
        """The next :meth:`update` takes ``screened`` as its :meth:`screen` (a caller that
        has just judged the nominal it will be given), instead of judging it again."""
        self._screened_next = list(screened)

    def set_obstacles(self, discs: ArrayLike | None) -> None:
        """The discs at each predicted step t = 1 ... N, shape (N, n, 3), or None (static).

        For moving obstacles: the next :meth:`update` takes the half-space of row (t, j)
        against disc j where it is at step t; the row count and the sparsity pattern stay
        those of construction (n discs per step).

        Raises
        ------
        ValueError
            If ``discs`` does not have the shape (N, n, 3) of this QP.
        """
        if discs is None:
            self.step_obstacles = None
            return
        discs = np.asarray(discs, dtype=float)
        if discs.shape != (self.horizon, self.n_obstacles, 3):
            raise ValueError(
                f"discs must have shape ({self.horizon}, {self.n_obstacles}, 3), got {discs.shape}"
            )
        self.step_obstacles = discs
        if self.screen_distance is not None:  # what :meth:`screen` reads, once a step
            self._moving_rows = discs[:, self.n_static :].tolist()

    # ---------------------------------------------------------------------------------
    def _assemble_constraints(self) -> None:
        """A on its fixed pattern, with the gather that fills its values from ``_src``."""
        N, n_o, rho, dt = self.horizon, self.n_obstacles, self.slack_weights, self.dt
        layout = self.layout
        var, row = layout.variables, layout.rows
        n_vars, n_rows = layout.n_variables, layout.n_rows
        iu = var.controls.indices()  # (N, 2): u_t
        ix = var.states.indices()  # (N, 3): x_{t+1}
        js = var.slacks.indices()[:, 0]  # (N,): σ_{t+1} = ρ s_{t+1}
        rd = row.dynamics.indices()  # (N, 3)
        ri = row.inputs.indices()  # (N, 2)
        rs = row.slacks.indices()[:, 0]  # (N,)
        ro = row.obstacles.indices()  # (N, n_o)
        rb = row.box.indices()  # (N, 4)

        # Each update writes the varying values into ``self._src``:
        #   [ A_t[0:2, 2] for t = 1..N-1 (heading column) | B_t[0:2, 0] for t = 0..N-1 |
        #     normals (N, n_o, 2) | constants ]
        # and A.data is one gather from it. A dynamics row reads x_{t+1} − A_t x_t − B_t u_t.
        rows, cols, srcs = [], [], []
        n_a = 2 * (N - 1)
        n_b = 2 * N
        n_n = 2 * N * n_o
        n_varying = n_a + n_b + n_n
        consts: list[float] = []

        def add_const(r, c, value):
            value = np.broadcast_to(np.asarray(value, dtype=float), np.shape(r)).ravel()
            start = n_varying + len(consts)
            consts.extend(value.tolist())
            rows.append(np.ravel(r))
            cols.append(np.ravel(c))
            srcs.append(start + np.arange(value.size))

        add_const(rd, ix, 1.0)  # x_{t+1}
        add_const(rd[1:], ix[:-1], -1.0)  # −I of A_t on x_t, t >= 1 (x_0 is data)
        for k in range(2):  # −A_t[k, 2] on θ_t
            rows.append(rd[1:, k])
            cols.append(ix[:-1, 2])
            srcs.append(2 * np.arange(N - 1) + k)
        for k in range(2):  # −B_t[k, 0] on v_t
            rows.append(rd[:, k])
            cols.append(iu[:, 0])
            srcs.append(n_a + 2 * np.arange(N) + k)
        add_const(rd[:, 2], iu[:, 1], -dt)  # −B_t[2, 1] on ω_t
        add_const(ri, iu, 1.0)  # input bounds
        add_const(rs, js, 1.0)  # σ >= 0
        if n_o:  # obstacles: nᵀ p + σ / ρ >= ...
            for k in range(2):
                rows.append(ro.ravel())
                cols.append(np.repeat(ix[:, k], n_o))
                srcs.append(n_a + n_b + 2 * np.arange(N * n_o) + k)
            add_const(ro, np.repeat(js[:, None], n_o, axis=1), 1.0 / rho[:, None])
        # box: px + s >= lo, px − s <= hi, py + s >= lo, py − s <= hi
        coord = np.stack([ix[:, 0], ix[:, 0], ix[:, 1], ix[:, 1]], axis=1)
        add_const(rb, coord, 1.0)
        add_const(
            rb, np.repeat(js[:, None], 4, axis=1), np.array([1.0, -1.0, 1.0, -1.0]) / rho[:, None]
        )

        rows_a = np.concatenate(rows)
        cols_a = np.concatenate(cols)
        srcs_a = np.concatenate(srcs)
        self._src = np.zeros(n_varying + len(consts))
        self._src[n_varying:] = consts
        self._src_normals = self._src[n_a + n_b : n_varying]  # the view the normals go to
        # Tag each entry with its position, let scipy sort into CSC, read the order back.
        tag = sp.coo_matrix(
            (np.arange(1, len(rows_a) + 1, dtype=float), (rows_a, cols_a)), shape=(n_rows, n_vars)
        ).tocsc()
        tag.sort_indices()
        if tag.nnz != len(rows_a):  # pragma: no cover - a construction bug
            raise RuntimeError("duplicate entries in the QP pattern")
        self._a_gather = srcs_a[tag.data.astype(np.intp) - 1]
        self.A = sp.csc_matrix(
            (self._src[self._a_gather], tag.indices.copy(), tag.indptr.copy()),
            shape=(n_rows, n_vars),
        )

    def _assemble_cost(self) -> None:
        """P (constant) and the linear cost's fixed part; the views :meth:`update` writes."""
        N, rho, var = self.horizon, self.slack_weights, self.layout.variables
        n_vars = self.layout.n_variables
        self.stage_weights = self.gamma ** np.arange(N, dtype=float)  # on u_t and x_{t+1}
        w_x = self.stage_weights.copy()
        w_x[-1] *= self.terminal
        self.state_weights = w_x
        state_block = np.zeros((3, 3))
        state_block[:2, :2] = self.Q
        state_block[2, 2] = self.q_heading
        blocks = [2.0 * g * self.R for g in self.stage_weights]
        blocks += [2.0 * w * state_block for w in w_x]
        # ½ μ_t s_t² with μ_t scaled like ρ_t, in σ_t = ρ_t s_t
        blocks.append(np.diag(self.slack_quadratic * (rho / self.slack_penalty) / rho**2))
        self.P_full = sp.block_diag(blocks, format="csc")
        self.P = sp.triu(self.P_full, format="csc")
        self.linear_cost = np.zeros(n_vars)
        self.linear_cost[var.slacks.slice] = 1.0  # ρ s = σ
        self._cost_states = var.states.view(self.linear_cost)
        self._twoQw = 2.0 * self.Q  # r Q (Q symmetric), times w below
        self._w_col = w_x[:, None]
        self._wq = 2.0 * w_x * self.q_heading

    def _assemble_bounds(self) -> None:
        """The row bounds' fixed parts and the views that :meth:`update` writes."""
        row, n_rows = self.layout.rows, self.layout.n_rows
        self.lower = np.zeros(n_rows)
        self.upper = np.zeros(n_rows)
        row.inputs.view(self.lower)[:] = self.v_range[0], self.w_range[0]
        row.inputs.view(self.upper)[:] = self.v_range[1], self.w_range[1]
        self.lower[row.slacks.slice] = 0.0
        self.upper[row.slacks.slice] = np.inf
        self.upper[row.obstacles.slice] = np.inf
        self._lower_dyn = row.dynamics.view(self.lower)  # views, written by update
        self._upper_dyn = row.dynamics.view(self.upper)
        self._lower_obs = row.obstacles.view(self.lower)
        self._lower_box = row.box.view(self.lower)
        self._upper_box = row.box.view(self.upper)
        self._lower_box[:, 1::2] = -np.inf
        self._upper_box[:, 0::2] = np.inf
        self.set_margins(self.margins)

    # ---------------------------------------------------------------------------------
    def shift_indices(self, shift: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Index arrays moving a primal z and a dual y ``shift`` steps forward in time.

        ``z[primal]`` is the solution ``shift`` steps later: in every block of
        :attr:`layout` (controls, states, slacks; for ``y[dual]`` every row block), step t
        is taken from step t + shift and the last step repeated
        (:meth:`QPLayout.shift_indices`, cached per shift).
        """
        if shift not in self._shifts:
            self._shifts[shift] = self.layout.shift_indices(shift)
        return self._shifts[shift]

    def set_margins(self, margins: ArrayLike) -> None:
        """Set the back-off m_t of the obstacle and box rows, t = 1 ... N (metres).

        The box rows' bounds are written here; the obstacle rows' at the next
        :meth:`update` (their offsets depend on the nominal trajectory).
        """
        m = np.asarray(margins, dtype=float).reshape(self.horizon)
        self.margins = m.copy()
        xmin, xmax, ymin, ymax = self.bounds
        self._lower_box[:, 0] = xmin + m
        self._upper_box[:, 1] = xmax - m
        self._lower_box[:, 2] = ymin + m
        self._upper_box[:, 3] = ymax - m

    def update(
        self,
        x0: NDArray[np.float64],
        states: NDArray[np.float64],
        controls: NDArray[np.float64],
        references: NDArray[np.float64],
    ) -> None:
        """Re-linearise about a nominal trajectory; refresh the linear cost, bounds and A.

        The hot path: closed-form Jacobian entries (the same as :func:`linearize`, which
        uses ``sim``'s Jacobians and is what the tests compare against, when the nominal
        speeds are >= ``linearization_speed``), vectorised over the horizon, gathered
        into A's CSC data in place.

        Parameters
        ----------
        x0 : ndarray, shape (3,)
            The measured state (heading unwrapped consistently with ``states``).
        states : ndarray, shape (N + 1, 3)
            Nominal states x̄_0 ... x̄_N (x̄_0 is taken to be ``x0``).
        controls : ndarray, shape (N, 2)
            Nominal controls ū_0 ... ū_{N-1}.
        references : ndarray, shape (N, 3)
            r_1 ... r_N with the headings already unwrapped (:func:`unwrap_headings`).
        """
        N = self.horizon
        dt = self.dt
        self.x0 = x0
        self.nominal_states = states
        self.nominal_controls = controls
        self.references = references
        theta = states[:N, 2].copy()
        theta[0] = x0[2]
        dv = dt * np.maximum(controls[:, 0], self.linearization_speed)
        cos, sin = np.cos(theta), np.sin(theta)
        src = self._src
        n_a = 2 * (N - 1)
        # −A_t[0, 2] = dt v sin θ, −A_t[1, 2] = −dt v cos θ, for t >= 1
        a = src[:n_a].reshape(N - 1, 2)
        a[:, 0] = dv[1:] * sin[1:]
        a[:, 1] = -dv[1:] * cos[1:]
        b = src[n_a : n_a + 2 * N].reshape(N, 2)  # −B_t[:2, 0] = −dt (cos θ, sin θ)
        b[:, 0] = -dt * cos
        b[:, 1] = -dt * sin
        # right-hand side c_t = f(x̄, ū) − A x̄ − B ū; for t = 0 it is c_0 + A_0 x_0 = x_0
        dyn = self._lower_dyn
        dyn[:, 0] = dv * sin * theta
        dyn[:, 1] = -dv * cos * theta
        dyn[:, 2] = 0.0
        dyn[0] = x0
        self._upper_dyn[:] = dyn
        if self.n_obstacles:
            self._update_obstacle_rows(x0, states, references)
        np.take(src, self._a_gather, out=self.A.data)
        # linear cost: −2 w Q r for the positions, −2 w q_heading α for the headings
        targets = references[:, :2]
        if self.position_targets is not None:
            targets = self.position_targets(states[1:, :2], targets)
        self.targets = targets
        self._cost_states[:, :2] = -self._w_col * (targets @ self._twoQw)
        self._cost_states[:, 2] = -self._wq * references[:, 2]

    def _update_obstacle_rows(
        self, x0: NDArray[np.float64], states: NDArray[np.float64], references: NDArray[np.float64]
    ) -> None:
        """The obstacles' half-spaces about the nominal (guided, or hulled, where set):
        their normals into A's varying entries (``_src``) and their bounds in place; the
        rows of the moving discs screened out (:meth:`screen`) relaxed."""
        discs = self.obstacles if self.step_obstacles is None else self.step_obstacles
        screened = self._screened_next
        if screened is None:
            screened = self.screen(x0, states[1:, :2])
        self._screened_next = None
        self.screened = screened
        if len(screened) == self.n_obstacles:  # every disc is out of the way
            self._lower_obs[:] = -np.inf
            return
        normals, offsets = halfspaces(
            states[1:, :2], discs, fallback=x0[:2], out=self._tangent_buffers
        )
        tangents = normals
        if self.step_obstacles is None:  # the guide and the hull: static discs only
            if self.halfspace_guide and self.guide_applies:
                normals = guided_normals(
                    states[1:, :2],
                    references,
                    self.obstacles,
                    self.margins,
                    normals,
                    self.guide_reach,
                    self.bounds,
                )
            if self.gap_hull:
                normals = hull_normals(
                    states[1:, :2], self.obstacles, self.margins, normals, self._pairs
                )
        if normals is not tangents:  # a guide or hull normal replaced a tangent (the
            # tangents were written into A's varying entries; these replace them)
            offsets = halfspace_offsets(normals, self.obstacles)
            self._src_normals[:] = normals.ravel()
        self.normals, self.offsets = normals, offsets
        sides = None
        if self._gaps is not None and self.step_obstacles is None:
            sides = self._gap_sides(states[1:, :2], references[:, :2])
        if sides is None:
            np.add(offsets, self.margins[:, None], out=self._lower_obs)
            if self._box_capped:
                self.set_margins(self.margins)
                self._box_capped = False
        else:  # the walls' columns, then the discs'
            np.add(offsets, sides[:, 4:], out=self._lower_obs)
            xmin, xmax, ymin, ymax = self.bounds
            self._lower_box[:, 0] = xmin + sides[:, 0]
            self._upper_box[:, 1] = xmax - sides[:, 1]
            self._lower_box[:, 2] = ymin + sides[:, 2]
            self._upper_box[:, 3] = ymax - sides[:, 3]
            self._box_capped = True
        if screened:
            self._lower_obs[:, screened] = -np.inf

    def _gap_sides(
        self, positions: NDArray[np.float64], references: NDArray[np.float64]
    ) -> NDArray[np.float64] | None:
        """:func:`mpc.linearize.gap_margins` for the nominal positions and references of
        steps 1 ... N (each wall's, then each disc's back-off), or None."""
        return gap_margins(
            distances(positions, self.bounds, self.obstacles),
            distances(references, self.bounds, self.obstacles),
            self.margins,
            self._gaps,
        )

    def screen(
        self,
        x0: NDArray[np.float64],
        positions: NDArray[np.float64],
        margins: NDArray[np.float64] | None = None,
    ) -> list[int]:
        """The moving discs whose edge is farther than ``screen_distance`` beyond m_t from
        the nominal position p̄_t (``positions``, shape (N, 2)) at every step t, where each
        is at that step, and beyond m_1 + max|v| dt from ``x0`` at step 1: relaxing their
        rows leaves a solution near the nominal unchanged, and any first step x_1 (within
        max|v| dt of x_0) outside m_1 of them, as if they had rows. ``margins``: the m_t
        to judge by (default this QP's). In scalar arithmetic, stopping at a disc's first
        near step (a few moving discs over N steps: numpy's per-call overhead would be
        most of it)."""
        if self.step_obstacles is None or self.screen_distance is None:
            return []
        far = self.screen_distance
        first = self.n_static
        moving = self._moving_rows  # (N, m, 3) as lists, from set_obstacles
        margins = (self.margins if margins is None else margins).tolist()
        reach = self._step_reach + margins[0]
        x, y = float(x0[0]), float(x0[1])
        rows = None
        out = []
        for j in range(self.n_obstacles - first):
            cx, cy, r = moving[0][j]
            if math.hypot(x - cx, y - cy) - r <= reach:
                continue
            if rows is None:
                rows = list(zip(positions.tolist(), margins, moving))
            for (px, py), m, discs in rows:
                cx, cy, r = discs[j]
                if math.hypot(px - cx, py - cy) - r - m <= far:
                    break
            else:
                out.append(first + j)
        return out

    def dynamics(
        self,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(A_t, B_t, c_t) of the last update, from :func:`linearize` (the reference).

        The heading column uses the floored speed of :meth:`update`; B_t the true one.
        """
        nominal = self.nominal_states[: self.horizon].copy()
        nominal[0] = self.x0
        controls = self.nominal_controls
        A, _, c = linearize(
            nominal,
            np.column_stack([np.maximum(controls[:, 0], self.linearization_speed), controls[:, 1]]),
            self.dt,
        )
        _, B, _ = linearize(nominal, controls, self.dt)
        return A, B, c

    def constant_cost(self) -> float:
        """The cost's constant term Σ w_t (r_tᵀ Q r_t + q_heading α_t²) at the last update
        (r_t the positions the cost pulls at, :attr:`targets`)."""
        r = self.references
        p = self.targets
        quad = ((p @ self.Q) * p).sum(axis=1) + self.q_heading * r[:, 2] ** 2
        return float(self.state_weights @ quad)

    def objective(self, z: NDArray[np.float64]) -> float:
        """The full cost at z (in the QP's scaled layout), constant term included."""
        return float(0.5 * z @ (self.P_full @ z) + self.linear_cost @ z + self.constant_cost())

    def unpack(
        self, z: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Split z into controls (N, 2), states x_1 ... x_N (N, 3) and slacks s (N,).

        The controls and states are views into z; the slacks are unscaled (σ / ρ).
        """
        var = self.layout.variables
        return var.controls.view(z), var.states.view(z), z[var.slacks.slice] / self.slack_weights

    def pack(
        self,
        controls: NDArray[np.float64],
        states: NDArray[np.float64],
        slacks: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """Stack controls (N, 2), states x_1 ... x_N (N, 3) and slacks s (N,) into z."""
        var = self.layout.variables
        z = np.empty(self.layout.n_variables)
        z[var.controls.slice] = np.ravel(controls)
        z[var.states.slice] = np.ravel(states)
        z[var.slacks.slice] = 0.0 if slacks is None else np.ravel(slacks) * self.slack_weights
        return z

    def violation(self, z: NDArray[np.float64]) -> float:
        """Largest violation of lower <= A z <= upper at z (0 if feasible)."""
        az = self.A @ z
        return float(
            max(np.max(self.lower - az, initial=0.0), np.max(az - self.upper, initial=0.0))
        )
