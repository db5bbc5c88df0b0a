"""The tracking QP: linearisation, half-spaces, margins, the assembled matrices."""

from __future__ import annotations

import numpy as np
import pytest

import mpc
import sim
from mpc.problem import (
    TrackingQP,
    halfspaces,
    linearize,
    noise_margins,
    position_std,
    unwrap_headings,
)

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


def test_sparsity_pattern_is_fixed():
    rng = np.random.default_rng(5)
    qp = _qp(6)
    indices, indptr = qp.A.indices.copy(), qp.A.indptr.copy()
    for _ in range(3):
        states, controls = _random_nominal(rng, 6)
        controls[2, 0] = 0.0  # zero values stay stored
        qp.update(states[0], states, controls, np.zeros((6, 3)))
        assert np.array_equal(qp.A.indices, indices)
        assert np.array_equal(qp.A.indptr, indptr)


def test_shift_indices_move_blocks():
    qp = _qp(4)
    U = np.arange(8.0).reshape(4, 2)
    X = 100 + np.arange(12.0).reshape(4, 3)
    S = np.array([1.0, 2.0, 3.0, 4.0])
    z = qp.pack(U, X, S)
    primal, _ = qp.shift_indices(1)
    U1, X1, S1 = qp.unpack(z[primal])
    np.testing.assert_allclose(U1, U[[1, 2, 3, 3]])
    np.testing.assert_allclose(X1, X[[1, 2, 3, 3]])
    np.testing.assert_allclose(S1, S[[1, 2, 3, 3]])


def test_exports():
    # the order of __all__ is ruff's (RUF022); here: no duplicates, and every name exists
    assert len(set(mpc.__all__)) == len(mpc.__all__)
    for name in mpc.__all__:
        assert hasattr(mpc, name)
