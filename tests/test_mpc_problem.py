"""The tracking QP: linearisation, half-spaces, margins, the assembled matrices."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

import mpc
import sim
from mpc.linearize import halfspaces, linearize, unwrap_headings
from mpc.qp import TrackingQP
from sim.safety.backoff import noise_margins, position_std

DT = 0.5


def _qp(horizon: int = 5, obstacles=((-2.0, -2.0, 0.5), (1.0, 2.0, 0.5)), **kw) -> TrackingQP:
    args = dict(
        horizon=horizon,
        dt=DT,
        obstacles=np.array(obstacles, dtype=float).reshape(-1, 3),
        bounds=(-3.0, 3.0, -3.0, 3.0),
        v_range=(0.0, 1.0),
        w_range=(-1.0, 1.0),
        Q=np.array([[1.0, 0.2], [0.2, 0.5]]),
        q_heading=0.3,
        R=np.diag([0.1, 0.05]),
        gamma=0.8,
        terminal=3.0,
        margins=np.linspace(0.1, 0.3, horizon),
        slack_penalty=20.0,
        slack_quadratic=100.0,
    )
    args.update(kw)
    return TrackingQP(**args)


def _random_nominal(rng, horizon):
    states = np.column_stack(
        [
            rng.uniform(-2.5, 2.5, horizon + 1),
            rng.uniform(-2.5, 2.5, horizon + 1),
            rng.uniform(-7, 7, horizon + 1),
        ]
    )
    controls = np.column_stack([rng.uniform(0.2, 1, horizon), rng.uniform(-1, 1, horizon)])
    return states, controls


def test_linearize_matches_finite_differences():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(6, 3)) * [1, 1, 4]
    u = np.column_stack([rng.uniform(0, 1, 6), rng.uniform(-1, 1, 6)])
    A, B, c = linearize(x, u, DT)

    def f(x, u):  # the Euler step without wrapping
        return x + DT * np.stack(
            [np.cos(x[..., 2]) * u[..., 0], np.sin(x[..., 2]) * u[..., 0], u[..., 1]], -1
        )

    h = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        fd = (f(x + e, u) - f(x - e, u)) / (2 * h)
        np.testing.assert_allclose(A[:, :, i], fd, atol=1e-8)
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        fd = (f(x, u + e) - f(x, u - e)) / (2 * h)
        np.testing.assert_allclose(B[:, :, i], fd, atol=1e-8)
    # the affine model reproduces the step at the nominal point
    pred = np.einsum("tij,tj->ti", A, x) + np.einsum("tij,tj->ti", B, u) + c
    np.testing.assert_allclose(pred, f(x, u), atol=1e-12)


def test_qp_rows_equal_the_reference_linearisation():
    """The hot path's closed-form entries agree with linearize() (sim's Jacobians)."""
    rng = np.random.default_rng(1)
    N = 6
    qp = _qp(N)
    states, controls = _random_nominal(rng, N)
    x0 = states[0].copy()
    refs = np.column_stack([rng.uniform(-2, 2, (N, 2)), rng.uniform(-3, 3, N)])
    qp.update(x0, states, controls, refs)
    A, B, c = qp.dynamics()
    # build the dynamics rows x_{t+1} - A_t x_t - B_t u_t = c_t (+ A_0 x_0) from blocks
    dense = qp.A.toarray()
    for t in range(N):
        rows = dense[3 * t : 3 * t + 3]
        np.testing.assert_allclose(rows[:, 2 * N + 3 * t : 2 * N + 3 * t + 3], np.eye(3))
        np.testing.assert_allclose(rows[:, 2 * t : 2 * t + 2], -B[t], atol=1e-12)
        if t > 0:
            np.testing.assert_allclose(
                rows[:, 2 * N + 3 * (t - 1) : 2 * N + 3 * t], -A[t], atol=1e-12
            )
    rhs = c.copy()
    rhs[0] += A[0] @ x0
    np.testing.assert_allclose(qp.lower[qp.layout.rows.dynamics.slice], rhs.ravel(), atol=1e-12)
    np.testing.assert_allclose(qp.upper[qp.layout.rows.dynamics.slice], rhs.ravel(), atol=1e-12)


def test_first_prediction_is_exact():
    """x_1 = step(x_0, u_0) for any u_0: the first step's model is exact."""
    rng = np.random.default_rng(2)
    N = 4
    qp = _qp(N, linearization_speed=0.3)
    states, controls = _random_nominal(rng, N)
    x0 = states[0]
    qp.update(x0, states, controls, np.zeros((N, 3)))
    dense = qp.A.toarray()
    u0 = np.array([0.7, -0.4])
    # row block 0: x_1 - B_0 u_0 = l  ->  x_1 = l + B_0 u_0
    x1 = qp.lower[:3] - dense[:3, :2] @ u0
    expected = x0 + DT * np.array([np.cos(x0[2]) * u0[0], np.sin(x0[2]) * u0[0], u0[1]])
    np.testing.assert_allclose(x1, expected, atol=1e-12)


@pytest.mark.parametrize(
    ("point", "inside"),
    [((1.0, 2.8), False), ((1.0, 2.4), True), ((1.7, 2.0), False), ((1.4, 2.1), True)],
)
def test_halfspace_row_separates_points(point, inside):
    """The obstacle row's bound holds for a point outside the disc + margin, not inside."""
    N = 3
    margin = 0.1
    qp = _qp(N, obstacles=[(1.0, 2.0, 0.5)], margins=np.full(N, margin))
    p = np.array(point)
    states = np.tile([*p, 0.0], (N + 1, 1))  # nominal on the point: normal through it
    qp.update(np.array([0.0, 0.0, 0.0]), states, np.full((N, 2), 0.5), np.zeros((N, 3)))
    z = qp.pack(np.zeros((N, 2)), np.tile([*p, 0.0], (N, 1)))
    row = qp.A[qp.layout.rows.obstacles.slice].toarray()[0]
    lhs = row @ z
    dist = np.linalg.norm(p - [1.0, 2.0])
    assert (lhs < qp.lower[qp.layout.rows.obstacles.slice][0]) == inside
    np.testing.assert_allclose(
        lhs - qp.lower[qp.layout.rows.obstacles.slice][0], dist - 0.5 - margin, atol=1e-12
    )


def test_halfspace_never_contains_the_disc():
    rng = np.random.default_rng(3)
    obstacles = np.array([[0.3, -0.2, 0.6], [-1.0, 1.0, 0.3]])
    nominal = rng.uniform(-3, 3, (50, 2))
    normals, offsets = halfspaces(nominal, obstacles)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0)
    ang = rng.uniform(0, 2 * np.pi, 200)
    for j, (cx, cy, r) in enumerate(obstacles):
        rad = r * np.sqrt(rng.uniform(0, 1, 200))
        disc = np.column_stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)])
        # every disc point violates (or touches) every half-space n.p >= offset
        assert np.all(disc @ normals[:, j, :].T <= offsets[None, :, j] + 1e-12)


def test_halfspace_degenerate_nominal_uses_fallback_direction():
    normals, _ = halfspaces([[1.0, 2.0]], [[1.0, 2.0, 0.5]], fallback=[1.0, 3.0])
    np.testing.assert_allclose(normals[0, 0], [0.0, 1.0])
    normals, _ = halfspaces([[1.0, 2.0]], [[1.0, 2.0, 0.5]])
    np.testing.assert_allclose(normals[0, 0], [1.0, 0.0])


def test_position_std_is_the_open_loop_spread_of_the_euler_unicycle():
    """σ_t against a Monte Carlo of the noisy open-loop rollout at full speed."""
    std = (0.04, 0.03, 0.004)
    t = np.arange(1, 7)
    sum_sq = np.array([sum(s * s for s in range(1, k)) for k in t])
    sigma = np.sqrt(t * 0.04**2 + (DT * 0.004) ** 2 * sum_sq)
    np.testing.assert_allclose(position_std(6, std, DT, 1.0), sigma)
    capped = position_std(6, std, DT, 1.0, backoff_steps=2)
    np.testing.assert_allclose(capped[:2], sigma[:2])
    np.testing.assert_allclose(capped[2:], sigma[1])
    # heading along y: the x spread (σ_x plus the heading noise carried) is the worst one
    rng = np.random.default_rng(0)
    x = np.zeros((200_000, 3))
    x[:, 2] = np.pi / 2
    spread = []
    for _ in range(6):
        u = np.column_stack([np.ones(len(x)), np.zeros(len(x))])
        x = sim.step(x, u, DT, rng.standard_normal(x.shape) * std)
        spread.append(x[:, 0].std())
    np.testing.assert_allclose(spread, sigma, rtol=0.01)


def test_noise_margins_add_floor_first_step_and_later_spread():
    std = (0.04, 0.03, 0.004)
    sigma = position_std(6, std, DT, 1.0)
    m = noise_margins(6, std, DT, 1.0, margin=0.05, backoff=2.0, first_backoff=4.5)
    np.testing.assert_allclose(m, 0.05 + 4.5 * sigma[0] + 2.0 * np.sqrt(sigma**2 - sigma[0] ** 2))
    assert m[0] == pytest.approx(0.05 + 4.5 * 0.04)
    assert np.all(np.diff(m) > 0)
    same = noise_margins(6, std, DT, 1.0, margin=0.05, backoff=2.0)  # κ₁ = κ
    assert same[0] == pytest.approx(0.05 + 2.0 * 0.04)


def test_unwrap_headings_is_continuous_from_the_heading():
    angles = sim.wrap_angle(np.array([3.0, 3.1, 3.2, 3.3, 3.4, -3.0]) + 0.0)
    out = unwrap_headings(-3.1, angles)  # -3.1 is within pi of 3.0 + 2 pi k for k = -1
    assert abs(out[0] - (-3.1)) <= np.pi
    assert np.all(np.abs(np.diff(out)) <= np.pi)
    np.testing.assert_allclose(sim.wrap_angle(out), sim.wrap_angle(angles), atol=1e-12)


def test_cost_matches_explicit_formula():
    rng = np.random.default_rng(4)
    N = 5
    qp = _qp(N)
    states, controls = _random_nominal(rng, N)
    refs = np.column_stack([rng.uniform(-2, 2, (N, 2)), rng.uniform(-3, 3, N)])
    qp.update(states[0], states, controls, refs)
    U = rng.normal(size=(N, 2))
    X = rng.normal(size=(N, 3))
    S = rng.uniform(0, 0.2, N)
    z = qp.pack(U, X, S)
    g = 0.8 ** np.arange(N)
    w = g.copy()
    w[-1] *= 3.0
    e = X[:, :2] - refs[:, :2]
    expected = (
        np.sum(w * np.einsum("ti,ij,tj->t", e, qp.Q, e))
        + np.sum(w * 0.3 * (X[:, 2] - refs[:, 2]) ** 2)
        + np.sum(g * np.einsum("ti,ij,tj->t", U, qp.R, U))
        + np.sum(20.0 * S + 0.5 * 100.0 * S**2)
    )
    np.testing.assert_allclose(qp.objective(z), expected, rtol=1e-10)
    _, _, S2 = qp.unpack(z)
    np.testing.assert_allclose(S2, S)


# --- the documented layout, spelled out independently of mpc.QPLayout ------------------
# z = [u_0 ... u_{N-1}, x_1 ... x_N, σ_1 ... σ_N]; rows: dynamics (3N), inputs (2N),
# slacks (N), obstacles (N n_obs), box (4N), each block stacked by prediction step.


def _iu(N, t, k):  # u_t, component k
    return 2 * t + k


def _ix(N, t, k):  # x_{t+1}, component k
    return 2 * N + 3 * t + k


def _js(N, t):  # σ_{t+1}
    return 5 * N + t


def _dense_qp(qp, x0, states, controls, references):
    """A, lower, upper and the linear cost assembled densely, entry by entry, from
    linearize() and halfspaces() at the documented positions."""
    N, n_o = qp.horizon, qp.n_obstacles
    n, m = 6 * N, (10 + n_o) * N
    row_in, row_sl, row_ob, row_bx = 3 * N, 5 * N, 6 * N, 6 * N + n_o * N
    nominal = states[:N].copy()
    nominal[0] = x0
    floored = np.column_stack([np.maximum(controls[:, 0], qp.linearization_speed), controls[:, 1]])
    A_t, _, c_t = linearize(nominal, floored, qp.dt)  # heading column at the floored speed
    _, B_t, _ = linearize(nominal, controls, qp.dt)
    rho = np.full(N, qp.slack_penalty)
    rho[0] *= qp.first_step_penalty
    A = np.zeros((m, n))
    lower, upper = np.zeros(m), np.zeros(m)
    for t in range(N):
        for k in range(3):  # x_{t+1} − A_t x_t − B_t u_t = c_t (+ A_0 x_0 at t = 0)
            r = 3 * t + k
            A[r, _ix(N, t, k)] = 1.0
            for i in range(2):
                A[r, _iu(N, t, i)] = -B_t[t, k, i]
            if t > 0:
                for i in range(3):
                    A[r, _ix(N, t - 1, i)] = -A_t[t, k, i]
            rhs = c_t[t, k] + (A_t[0, k] @ x0 if t == 0 else 0.0)
            lower[r] = upper[r] = rhs
        for k, (lo, hi) in enumerate([qp.v_range, qp.w_range]):
            r = row_in + 2 * t + k
            A[r, _iu(N, t, k)] = 1.0
            lower[r], upper[r] = lo, hi
        A[row_sl + t, _js(N, t)] = 1.0
        lower[row_sl + t], upper[row_sl + t] = 0.0, np.inf
    normals, offsets = halfspaces(states[1:, :2], qp.obstacles, fallback=x0[:2])
    for t in range(N):
        for j in range(n_o):
            r = row_ob + n_o * t + j
            A[r, _ix(N, t, 0)], A[r, _ix(N, t, 1)] = normals[t, j]
            A[r, _js(N, t)] = 1.0 / rho[t]
            lower[r], upper[r] = offsets[t, j] + qp.margins[t], np.inf
        xmin, xmax, ymin, ymax = qp.bounds
        mt = qp.margins[t]
        for k, (coord, sign, lo, hi) in enumerate(
            [
                (0, 1.0, xmin + mt, np.inf),
                (0, -1.0, -np.inf, xmax - mt),
                (1, 1.0, ymin + mt, np.inf),
                (1, -1.0, -np.inf, ymax - mt),
            ]
        ):
            r = row_bx + 4 * t + k
            A[r, _ix(N, t, coord)] = 1.0
            A[r, _js(N, t)] = sign / rho[t]
            lower[r], upper[r] = lo, hi
    w = qp.gamma ** np.arange(N)
    w[-1] *= qp.terminal
    cost = np.zeros(n)
    for t in range(N):
        cost[_ix(N, t, 0) : _ix(N, t, 2)] = -2.0 * w[t] * (qp.Q @ references[t, :2])
        cost[_ix(N, t, 2)] = -2.0 * w[t] * qp.q_heading * references[t, 2]
        cost[_js(N, t)] = 1.0
    return A, lower, upper, cost


def _nominal_cases(rng, N, obstacles):
    """Very different nominal trajectories: random, stopped, headings at ±π, on a centre."""
    cases = []
    states, controls = _random_nominal(rng, N)
    cases.append(("random", states, controls))
    stopped = states.copy()
    stopped[:, :2] = stopped[0, :2]  # standing still, turning
    still = controls.copy()
    still[:, 0] = 0.0  # nominal speed 0
    cases.append(("stopped", stopped, still))
    pm_pi = states.copy()
    pm_pi[:, 2] = np.where(np.arange(N + 1) % 2, np.pi - 1e-12, -np.pi + 1e-12)
    pm_pi[-1, 2] = np.pi
    cases.append(("headings at ±π", pm_pi, controls))
    big = states.copy()
    big[:, 2] += 6 * np.pi  # unwrapped far from [−π, π)
    cases.append(("unwrapped headings", big, controls * [0.01, 1.0]))
    centre = states.copy()
    centre[2:4, :2] = obstacles[1, :2]  # on an obstacle's centre: the fallback normal
    cases.append(("on a centre", centre, controls))
    return cases


@pytest.mark.parametrize("linearization_speed", [0.0, 0.3])
def test_update_writes_every_value_in_its_slot_on_a_fixed_pattern(linearization_speed):
    """The sparsity pattern is fixed, P is constant, and after every update A, the bounds
    and the linear cost equal a dense assembly from linearize() and halfspaces()."""
    rng = np.random.default_rng(5)
    N = 6
    obstacles = np.array([(-2.0, -2.0, 0.5), (1.0, 2.0, 0.5), (0.0, 0.5, 0.3)])
    qp = _qp(
        N,
        obstacles=obstacles,
        linearization_speed=linearization_speed,
        first_step_penalty=4.0,
    )
    indices, indptr, nnz = qp.A.indices.copy(), qp.A.indptr.copy(), qp.A.nnz
    P = (qp.P.data.copy(), qp.P.indices.copy(), qp.P.indptr.copy())
    P_full = qp.P_full.toarray()
    margin_sets = [np.zeros(N), np.linspace(0.05, 0.6, N), np.full(N, 2.0)]
    for i, (label, states, controls) in enumerate(_nominal_cases(rng, N, obstacles)):
        qp.set_margins(margin_sets[i % len(margin_sets)])
        refs = np.column_stack([rng.uniform(-40, 40, (N, 2)), rng.choice([-np.pi, np.pi, 20.0], N)])
        x0 = states[0] + [0.1, -0.2, 0.05]  # x0 is not x̄_0: the update must use x0
        qp.update(x0, states, controls, refs)
        assert np.array_equal(qp.A.indices, indices), label
        assert np.array_equal(qp.A.indptr, indptr), label
        assert qp.A.nnz == nnz, label
        assert np.array_equal(qp.P.data, P[0]) and np.array_equal(qp.P.indices, P[1])
        assert np.array_equal(qp.P.indptr, P[2]) and np.array_equal(qp.P_full.toarray(), P_full)
        A, lower, upper, cost = _dense_qp(qp, x0, states, controls, refs)
        np.testing.assert_allclose(qp.A.toarray(), A, rtol=0, atol=1e-12, err_msg=label)
        np.testing.assert_allclose(qp.lower, lower, rtol=0, atol=1e-12, err_msg=label)
        np.testing.assert_allclose(qp.upper, upper, rtol=0, atol=1e-12, err_msg=label)
        np.testing.assert_allclose(qp.linear_cost, cost, rtol=1e-14, atol=1e-12, err_msg=label)


def test_layout_names_the_documented_blocks():
    N, n_o = 4, 3
    layout = _qp(N, obstacles=[(-1.0, 0.0, 0.2), (1.0, 0.0, 0.2), (0.0, 1.0, 0.2)]).layout
    assert layout == mpc.QPLayout.for_horizon(N, n_o)
    var, row = layout.variables, layout.rows
    expected_var = [("controls", 0, 2), ("states", 2 * N, 3), ("slacks", 5 * N, 1)]
    expected_row = [
        ("dynamics", 0, 3),
        ("inputs", 3 * N, 2),
        ("slacks", 5 * N, 1),
        ("obstacles", 6 * N, n_o),
        ("box", 6 * N + n_o * N, 4),
    ]
    for blocks, expected in ((var.blocks, expected_var), (row.blocks, expected_row)):
        assert [(b.name, b.start, b.width) for b in blocks] == expected
        assert all(b.steps == N for b in blocks)
    assert layout.n_variables == 6 * N and layout.n_rows == (10 + n_o) * N
    assert var.states.slice == slice(2 * N, 5 * N)
    np.testing.assert_array_equal(row.box.indices()[1], 6 * N + n_o * N + 4 + np.arange(4))
    z = np.arange(6.0 * N)
    assert np.shares_memory(var.states.view(z), z)
    np.testing.assert_array_equal(var.states.view(z)[2], z[2 * N + 6 : 2 * N + 9])


@pytest.mark.parametrize("shift", [1, 2, 3, 4, 7])
def test_primal_shift_moves_every_block_one_step_and_repeats_the_last(shift):
    N = 4
    qp = _qp(N, first_step_penalty=3.0)
    U = np.arange(8.0).reshape(N, 2)
    X = 100 + np.arange(12.0).reshape(N, 3)
    S = np.array([1.0, 2.0, 3.0, 4.0])
    z = qp.pack(U, X, S)
    primal, _ = qp.shift_indices(shift)
    src = np.minimum(np.arange(N) + shift, N - 1)
    U1, X1, S1 = qp.unpack(z[primal])
    np.testing.assert_array_equal(U1, U[src])
    np.testing.assert_array_equal(X1, X[src])
    # the slacks are stored scaled by a per-step weight (heavier first step): the shift
    # moves the stored σ, so unpacking divides by the weight of the destination step
    np.testing.assert_array_equal(z[primal][5 * N :], z[5 * N :][src])
    np.testing.assert_allclose(S1 * qp.slack_weights, S[src] * qp.slack_weights[src])


@pytest.mark.parametrize("shift", [1, 2, 5, 9])
def test_dual_shift_moves_every_row_block_one_step_and_repeats_the_last(shift):
    N, n_o = 5, 2
    qp = _qp(N)
    assert qp.n_obstacles == n_o
    widths = {"dynamics": 3, "inputs": 2, "slacks": 1, "obstacles": n_o, "box": 4}
    # distinct values: block b, step t, component k -> 1000 b + 10 t + k
    blocks = {
        name: 1000 * b + 10 * np.arange(N)[:, None] + np.arange(w)[None, :]
        for b, (name, w) in enumerate(widths.items())
    }
    y = np.concatenate([blocks[name].ravel() for name in widths]).astype(float)
    assert len(y) == (10 + n_o) * N
    _, dual = qp.shift_indices(shift)
    shifted = y[dual]
    src = np.minimum(np.arange(N) + shift, N - 1)
    start = 0
    for name, w in widths.items():
        got = shifted[start : start + N * w].reshape(N, w)
        np.testing.assert_array_equal(got, blocks[name][src], err_msg=name)
        start += N * w
    assert start == len(shifted)


#: Modules kept only to re-export names from their new homes.
COMPATIBILITY = {"problem"}


def test_the_compatibility_module_re_exports_the_same_objects():
    import mpc.problem as problem

    for name in problem.__all__:
        value = getattr(problem, name)
        home = importlib.import_module(value.__module__)
        assert getattr(home, name) is value and name in home.__all__, name


def test_exports():
    """Each mpc module's __all__ lists exactly the public classes and functions it defines,
    and the package re-exports only names of its modules' __all__, the same objects."""
    import importlib
    import inspect
    import pkgutil

    listed_in_modules = {}
    for info in pkgutil.iter_modules(mpc.__path__):
        if info.name in COMPATIBILITY:
            continue
        module = importlib.import_module(f"mpc.{info.name}")
        listed = set(module.__all__)
        assert len(listed) == len(module.__all__), f"duplicates in {module.__name__}.__all__"
        defined = {
            name
            for name, value in vars(module).items()
            if not name.startswith("_")
            and (inspect.isclass(value) or inspect.isfunction(value))
            and value.__module__ == module.__name__
        }
        assert defined - listed == set(), f"{module.__name__}: public but not in __all__"
        for name in listed - defined:  # constants: defined here, not imported objects
            value = getattr(module, name)
            if info.ispkg and getattr(value, "__module__", "").startswith(module.__name__ + "."):
                continue  # a package re-exports its modules' names
            assert not (inspect.isclass(value) or inspect.isfunction(value)), (module, name)
        for name in listed:
            listed_in_modules.setdefault(name, getattr(module, name))
    for name in mpc.__all__:
        if getattr(getattr(mpc, name), "__module__", "").startswith("sim.safety."):
            continue  # the shared safety package's names, re-exported (sim.safety)
        assert name in listed_in_modules, f"mpc.{name} is not in any mpc module's __all__"
        assert getattr(mpc, name) is listed_in_modules[name], name
        value = getattr(mpc, name)
        if inspect.isclass(value) or inspect.isfunction(value):
            assert inspect.getdoc(value), f"mpc.{name} has no docstring"
    # the layout every backend reads is part of the public API
    assert "QPLayout" in mpc.__all__ and "TrackingQP" in mpc.__all__
