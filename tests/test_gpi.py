"""Tests of the gpi MDP: noise spreading, factored transitions, costs and the solver."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

import gpi
import sim
from gpi.solver import slice_data
from gpi.spreading import band, hat_weights, periodic_hat_weights, truncate
from gpi.sweeps import greedy_backup, policy_backup

TWO_PI = 2.0 * np.pi


def _nodes(data, n: int) -> np.ndarray:
    gaps = np.array(data.draw(st.lists(st.floats(0.05, 2.0), min_size=n - 1, max_size=n - 1)))
    return np.concatenate([[0.0], np.cumsum(gaps)]) - gaps.sum() / 2


# ------------------------------------------------------------------ spreading


@settings(max_examples=60, deadline=None)
@given(st.data(), st.integers(2, 12), st.floats(-20, 20), st.floats(0, 5))
def test_hat_weights_are_probabilities(data, n, mean, std):
    nodes = _nodes(data, n)
    w = hat_weights(np.array([mean, mean / 3]), nodes, std)
    assert w.shape == (2, n)
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(axis=-1), 1.0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.data(), st.integers(2, 12), st.floats(-30, 30))
def test_zero_noise_gives_interpolation_weights_of_the_mean(data, n, mean):
    nodes = _nodes(data, n)
    w = hat_weights(mean, nodes, 0.0)
    expected = [np.interp(mean, nodes, np.eye(n)[j]) for j in range(n)]  # clamps at the ends
    np.testing.assert_allclose(w, expected, atol=1e-12)
    assert np.count_nonzero(w > 1e-12) <= 2
    w_tiny = hat_weights(mean, nodes, 1e-9)
    np.testing.assert_allclose(w_tiny, expected, atol=1e-6)


def test_spreading_keeps_the_mean_inside_the_grid():
    # hats reproduce linear functions, so the spread's mean is the Gaussian's mean
    nodes = np.array([-3.0, -1.5, -0.7, -0.2, 0.0, 0.3, 0.9, 1.6, 3.0])
    for std in (0.01, 0.04, 0.2):
        for mean in (-0.55, 0.0, 0.11, 0.83):
            w = hat_weights(mean, nodes, std)
            assert w @ nodes == pytest.approx(mean, abs=1e-12)


def test_small_noise_spreads_over_neighbours_not_one_cell():
    # sigma << spacing and the mean near a node: the far side's neighbour gets its share
    nodes = np.array([-1.0, -0.3, 0.0, 0.3, 1.0])
    w = hat_weights(0.0, nodes, 0.04)
    assert w[2] < 1.0 and w[1] == pytest.approx(w[3]) and w[1] > 0
    # E[lambda_{+-1}] = E[|Y|] / (2 h) = sigma sqrt(2/pi) / (2 h) for Y ~ N(0, sigma^2)
    assert w[3] == pytest.approx(0.04 * np.sqrt(2 / np.pi) / (2 * 0.3), rel=1e-9)


def test_large_noise_approaches_the_gaussian_density():
    nodes = np.linspace(-10, 10, 401)
    h = nodes[1] - nodes[0]
    w = hat_weights(0.7, nodes, 1.5)
    pdf = np.exp(-0.5 * ((nodes - 0.7) / 1.5) ** 2) / (1.5 * np.sqrt(2 * np.pi))
    np.testing.assert_allclose(w, h * pdf, atol=2e-4)


def test_mass_beyond_an_end_goes_to_the_end_node():
    nodes = np.array([-1.0, 0.0, 1.0])
    w = hat_weights(5.0, nodes, 0.1)
    np.testing.assert_allclose(w, [0.0, 0.0, 1.0], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.floats(-10, 10), st.floats(0, 3), st.integers(-3, 3))
def test_periodic_weights_wrap(mean, std, turns):
    nodes = gpi.periodic_axis_nodes(12, 1.5)
    w = periodic_hat_weights(mean, nodes, std)
    assert np.all(w >= 0)
    assert w.sum() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(
        periodic_hat_weights(mean + turns * TWO_PI, nodes, std), w, atol=1e-9
    )


def test_periodic_weights_cross_minus_pi():
    nodes = gpi.periodic_axis_nodes(8)  # uniform, -pi ... 3 pi / 4
    h = TWO_PI / 8
    w = periodic_hat_weights(np.pi - h / 4, nodes, 0.0)  # between the last node and -pi
    assert w[-1] == pytest.approx(0.25) and w[0] == pytest.approx(0.75)
    assert np.count_nonzero(w > 1e-12) == 2


def test_truncate_keeps_the_band_probabilities():
    w = hat_weights(np.linspace(-1, 1, 7), np.linspace(-2, 2, 9), 0.3)
    idx, prob = band(w, 1e-3)
    dense = truncate(w, 1e-3)
    assert dense.dtype == np.float32
    np.testing.assert_array_equal(np.take_along_axis(dense, idx, axis=-1), prob)
    np.testing.assert_allclose(dense.sum(axis=-1), 1.0, atol=1e-6)


def test_band_renormalises_and_pads():
    w = np.array([[0.5, 0.5 - 1e-8, 1e-8, 0.0], [0.0, 0.0, 1.0, 0.0]])
    idx, prob = band(w, 1e-6)
    assert idx.shape == (2, 2) and idx.dtype == np.int32 and prob.dtype == np.float32
    np.testing.assert_allclose(prob.sum(axis=1), 1.0, atol=1e-7)
    assert list(idx[0]) == [0, 1] and prob[1].max() == 1.0


# ------------------------------------------------------------------ the MDP


def short_scenario(period: int = 6, obstacles=((0.5, 0.9, 0.3),)) -> sim.Scenario:
    """A short-period circle with one obstacle near it, for exact solves."""
    ref = sim.Circle(radius=0.8, period=period)
    return sim.Scenario(
        reference=ref,
        obstacles=np.array(obstacles, dtype=float).reshape(-1, 3),
        x0=np.array([0.8, -0.3, np.pi / 2]),
        noise_std=(0.1, 0.05, 0.2),
        name=f"circle-{period}",
    )


TINY = gpi.Grid(n_x=5, n_y=4, n_theta=6, n_v=2, n_w=3, extent=1.5, concentration=1.0)


@pytest.fixture(scope="module")
def course_small():
    return gpi.build(sim.course(), gpi.Grid.small())


def test_transition_rows_are_probabilities(course_small):
    mdp = course_small
    rng = np.random.default_rng(0)
    for t in rng.choice(mdp.n_t, 5, replace=False):
        for a in rng.choice(mdp.n_controls, 3, replace=False):
            p = mdp.transition_matrix(int(t), int(a))
            assert p.shape == (mdp.states_per_slice,) * 2
            assert p.data.min() >= 0
            np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-5)
    for spread in (mdp.heading_spread, mdp.x_spread, mdp.y_spread_t.swapaxes(-1, -2)):
        assert spread.dtype == np.float32 and spread.min() >= 0
        np.testing.assert_allclose(spread.sum(axis=-1), 1.0, atol=1e-5)


def _direct_row(scenario, grid, t, iv, iw, k, i, j):
    """The next-state distribution of one node by numerical integration of the hats."""
    refs = scenario.references(np.array([t, t + 1]))
    v, w = grid.control_values(scenario.v_range, scenario.w_range)
    x = np.array(
        [
            refs[0, 0] + grid.x_nodes[i],
            refs[0, 1] + grid.y_nodes[j],
            refs[0, 2] + grid.theta_nodes[k],
        ]
    )
    nxt = sim.step(x, np.array([v[iv], w[iw]]), scenario.dt)
    mean = [nxt[0] - refs[1, 0], nxt[1] - refs[1, 1], sim.wrap_angle(nxt[2] - refs[1, 2])]

    def spread(mu, std, nodes, period=None):
        y = np.linspace(mu - 9 * std, mu + 9 * std, 20001)
        pdf = np.exp(-0.5 * ((y - mu) / std) ** 2)
        pdf /= np.trapezoid(pdf, y)
        eye = np.eye(nodes.size)
        return np.array([np.trapezoid(np.interp(y, nodes, e, period=period) * pdf, y) for e in eye])

    sx, sy, sth = scenario.noise_std
    px = spread(mean[0], sx, grid.x_nodes)
    py = spread(mean[1], sy, grid.y_nodes)
    pth = spread(mean[2], sth, grid.theta_nodes, period=TWO_PI)
    return np.einsum("k,i,j->kij", pth, px, py).ravel()


def test_transitions_equal_a_direct_construction():
    scenario = short_scenario()
    mdp = gpi.build(scenario, TINY, prob_tol=0.0)
    rng = np.random.default_rng(1)
    n_th, n_x, n_y = TINY.slice_shape
    for _ in range(12):
        t, a = int(rng.integers(mdp.n_t)), int(rng.integers(mdp.n_controls))
        k, i, j = int(rng.integers(n_th)), int(rng.integers(n_x)), int(rng.integers(n_y))
        row = mdp.transition_matrix(t, a)[[(k * n_x + i) * n_y + j]].toarray().ravel()
        iv, iw = divmod(a, TINY.n_w)
        np.testing.assert_allclose(row, _direct_row(scenario, TINY, t, iv, iw, k, i, j), atol=2e-5)


def test_factors_multiply_to_the_transition_matrix():
    mdp = gpi.build(short_scenario(), TINY)
    position, heading = mdp.transition_factors(2, 4)
    assert sp.issparse(position) and sp.issparse(heading)
    np.testing.assert_allclose(
        (position @ heading).toarray(), mdp.transition_matrix(2, 4).toarray(), atol=1e-7
    )
    full = mdp.full_transitions()
    n = mdp.states_per_slice
    block = full[4][2 * n : 3 * n, 3 * n : 4 * n].toarray()
    np.testing.assert_allclose(block, mdp.transition_matrix(2, 4).toarray(), atol=1e-7)
    np.testing.assert_allclose(full[4].sum(axis=1), 1.0, atol=1e-5)


@pytest.mark.parametrize("grid", [TINY, gpi.Grid.small()], ids=["tiny", "small"])
def test_separable_backups_equal_the_materialised_transitions(grid):
    # the batched X (H V) Y^T products against the sparse (N x N) matrices, per control
    scenario = short_scenario() if grid is TINY else sim.course()
    mdp = gpi.build(scenario, grid)
    gamma = mdp.params.gamma
    rng = np.random.default_rng(3)
    cost = mdp.stage_costs().reshape(mdp.n_t, mdp.states_per_slice, mdp.n_controls)
    for t in (0, mdp.n_t // 2, mdp.n_t - 1):
        v_next = rng.uniform(0.0, 50.0, mdp.states_per_slice).astype(np.float32)
        v64 = v_next.astype(np.float64)
        q = np.stack(
            [mdp.transition_matrix(t, a) @ v64 for a in range(mdp.n_controls)], axis=1
        )  # (N, controls)
        q = cost[t] + gamma * q
        data = slice_data(mdp, t)
        values, actions = greedy_backup(data, v_next, gamma)
        scale = np.abs(v64).max()
        np.testing.assert_allclose(values, q.min(axis=1), rtol=1e-6, atol=1e-6 * scale)
        chosen = q[np.arange(mdp.states_per_slice), actions]
        np.testing.assert_allclose(chosen, q.min(axis=1), rtol=1e-6, atol=1e-6 * scale)
        fixed = rng.integers(mdp.n_controls, size=mdp.states_per_slice)
        fixed = np.where(np.isfinite(q[np.arange(q.shape[0]), fixed]), fixed, actions)
        evaluated = policy_backup(data, fixed, v_next, gamma)
        expected = q[np.arange(mdp.states_per_slice), fixed]
        np.testing.assert_allclose(evaluated, expected, rtol=1e-6, atol=1e-6 * scale)


def test_greedy_ties_go_to_the_lowest_control_index():
    mdp = gpi.build(short_scenario(), TINY, forbid_unsafe=False, R=[0.0, 0.0])
    data = slice_data(mdp, 0)
    _, actions = greedy_backup(data, np.zeros(mdp.states_per_slice, np.float32), 0.9)
    assert np.all(actions == 0)  # a constant next value: every control ties


def test_heading_error_wraps_in_the_transitions():
    # without heading noise each row of H[t, w] holds the periodic interpolation weights of
    # the wrapped mean eth + dt w + alpha_t - alpha_{t+1}; from the last node (just below
    # pi) a left turn must land next to -pi, not at the far end of the axis
    scenario = short_scenario().replace(
        noise_std=(0.1, 0.05, 0.0),
        reference=sim.Circle(radius=0.8, period=6, clockwise=True),
    )
    mdp = gpi.build(scenario, TINY, prob_tol=0.0)
    crossed = 0
    nodes = TINY.theta_nodes
    w_values = mdp.w_values
    for t in (0, 3):
        h = mdp.heading_spread[t]
        dalpha = mdp.references[t, 2] - mdp.references[t + 1, 2]
        for iw in range(TINY.n_w):
            for k in range(TINY.n_theta):
                mean = nodes[k] + scenario.dt * w_values[iw] + dalpha
                expected = [
                    np.interp(mean, nodes, np.eye(TINY.n_theta)[j], period=TWO_PI)
                    for j in range(TINY.n_theta)
                ]
                np.testing.assert_allclose(h[iw, k], expected, atol=1e-6)
                if np.pi + 0.05 < sim.wrap_angle(mean) + TWO_PI < nodes[0] + TWO_PI + 0.5:
                    # crossed +pi: the mass sits on -pi's node and its right neighbour
                    crossed += 1
                    assert h[iw, k, 0] > 0.3 and h[iw, k, 0] + h[iw, k, 1] == pytest.approx(1)
    assert crossed > 0


def test_costs_penalise_and_forbid_unsafe_nodes(course_small):
    mdp = course_small
    grid = mdp.grid
    assert mdp.unsafe.any() and not mdp.unsafe.all()
    t, i, j = np.argwhere(mdp.unsafe)[0]
    cost = mdp.state_cost[t].reshape(grid.slice_shape)
    assert cost[0, i, j] >= mdp.params.collision_cost
    # v = 0 keeps the position: it is forbidden only at unsafe nodes (and only when some
    # other speed is allowed); every node keeps at least one allowed speed
    assert mdp.forbidden.any()
    unsafe = np.broadcast_to(mdp.unsafe[:, None], (mdp.n_t, grid.n_theta, grid.n_x, grid.n_y))
    assert not (mdp.forbidden[:, 0] & ~unsafe.reshape(mdp.n_t, -1)).any()
    assert not mdp.forbidden.all(axis=1).any()


def test_grid_clearance_equals_the_scenario_clearance():
    from sim.geometry import grid_clearance

    scenario = sim.course()
    rng = np.random.default_rng(5)
    x = rng.uniform(-4, 4, (3, 2, 17))
    y = rng.uniform(-4, 4, (3, 2, 13))
    px, py = np.broadcast_arrays(x[..., :, None], y[..., None, :])
    expected = scenario.clearance(np.stack([px, py], axis=-1))
    np.testing.assert_array_equal(
        grid_clearance(x, y, scenario.bounds, scenario.obstacles), expected
    )


def _exact_policy_iteration(mdp):
    """Howard's policy iteration with dense linear solves: the exact optimal values."""
    p = [m.toarray() for m in mdp.full_transitions()]
    c = mdp.stage_costs()
    gamma = mdp.params.gamma
    n = mdp.n_states
    policy = np.where(np.isfinite(c), c, np.inf).argmin(axis=1)
    for _ in range(100):
        pp = np.stack([p[a][s] for s, a in enumerate(policy)])
        v = np.linalg.solve(np.eye(n) - gamma * pp, c[np.arange(n), policy])
        q = c + gamma * np.stack([pa @ v for pa in p], axis=1)
        new = q.argmin(axis=1)
        if np.all(q[np.arange(n), new] >= q[np.arange(n), policy] - 1e-12):
            return v, policy, q
        policy = new
    raise AssertionError("policy iteration did not converge")


def test_tiny_mdp_is_solved_exactly():
    mdp = gpi.build(short_scenario(), TINY, gamma=0.9, collision_cost=5.0)
    assert mdp.forbidden.any()
    v_exact, _, q = _exact_policy_iteration(mdp)
    assert np.allclose(q.min(axis=1), v_exact, atol=1e-9)  # Bellman optimality holds
    v, actions, result = gpi.solve_mdp(mdp, tol=1e-7, max_iters=500)
    assert result.success and result.residual <= 1e-7
    np.testing.assert_allclose(v.ravel(), v_exact, rtol=2e-6, atol=2e-6 * v_exact.max())
    # the greedy controls are optimal: their Q equals the optimum
    qa = q[np.arange(mdp.n_states), actions.ravel()]
    np.testing.assert_allclose(qa, v_exact, rtol=1e-5, atol=1e-5 * v_exact.max())


def test_reported_residual_is_the_exact_bellman_residual():
    mdp = gpi.build(short_scenario(period=5), TINY, gamma=0.97)
    v, _, result = gpi.solve_mdp(mdp, tol=1e-3, max_iters=50)
    p = mdp.full_transitions()
    c = mdp.stage_costs()
    v64 = v.ravel().astype(np.float64)
    tv = (c + mdp.params.gamma * np.stack([pa @ v64 for pa in p], axis=1)).min(axis=1)
    exact = np.abs(tv - v64).max() / np.abs(v64).max()
    assert result.residual == pytest.approx(exact, rel=1e-2, abs=1e-6)
    assert result.residual <= 1e-3 and result.success


def test_value_iteration_and_long_evaluation_agree(course_small):
    v1, a1, r1 = gpi.solve_mdp(course_small, tol=1e-6, eval_sweeps=1)
    v8, a8, r8 = gpi.solve_mdp(course_small, tol=1e-6, eval_sweeps=8)
    assert r1.success and r8.success
    assert r8.nsweeps > r8.nit  # evaluation sweeps did run
    np.testing.assert_allclose(v1, v8, rtol=0, atol=1e-4 * v1.max())
    assert np.mean(a1 == a8) > 0.98


def test_gauss_seidel_over_cyclic_time_converges_in_few_sweeps(course_small):
    _, _, result = gpi.solve_mdp(course_small, tol=1e-4)
    # one backward sweep chains n_t backups: the error shrinks by about gamma ** n_t
    assert result.nit <= 4
    assert all(b < a for a, b in zip(result.residuals, result.residuals[1:]))


def test_result_reports_like_optimize_result():
    policy = gpi.solve(short_scenario(), TINY, tol=1e-5, progress=False)
    res = policy.result
    for key in ("success", "status", "message", "nit", "residuals", "build_time", "solve_time"):
        assert key in res
    assert res.success and res.status == 0 and "converged" in res.message
    assert len(res.residuals) == res.nit and res.residual == res.residuals[-1]
    stopped = gpi.solve(short_scenario(), TINY, tol=1e-9, max_iters=1, progress=False).result
    assert not stopped.success and stopped.status == 1 and stopped.nit == 1


class _Aperiodic:
    period = None

    def __call__(self, k):
        k = np.asarray(k)
        return np.stack([0.01 * k, 0.0 * k, 0.0 * k], axis=-1)


def test_non_periodic_reference_is_rejected():
    scenario = sim.course().replace(reference=_Aperiodic())
    with pytest.raises(ValueError, match="periodic"):
        gpi.build(scenario, gpi.Grid.small())


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: gpi.Grid(n_x=1), r"n_x must be an int >= 2, got 1"),
        (lambda: gpi.Grid(n_theta=2.5), r"n_theta must be an int >= 3, got 2.5"),
        (lambda: gpi.Grid(extent=-1), r"extent must be a finite number > 0, got -1"),
        (lambda: gpi.Grid(concentration=-0.5), r"concentration must be .*got -0.5"),
        (
            lambda: gpi.Grid(n_v=200, n_w=200),
            r"n_v \* n_w must be <= 32767 \(int16 control indices\), got 200 \* 200 = 40000",
        ),
        (lambda: gpi.Parameters(gamma=1.0), r"gamma must be a finite number in \(0, 1\), got 1.0"),
        (lambda: gpi.Parameters(Q=[1.0, -1.0]), r"Q must be positive semi-definite"),
        (
            lambda: gpi.Parameters(R=[1.0, 2.0, 3.0]),
            r"R must be a \(2, 2\) matrix or \(2,\) diagonal",
        ),
        (lambda: gpi.Parameters(collision_cost=-1), r"collision_cost must be .* >= 0, got -1"),
        (
            lambda: gpi.Parameters(prob_tol=0.5),
            r"prob_tol must be a finite number in \[0, 0.01\], got 0.5",
        ),
        (lambda: gpi.Parameters(forbid_unsafe="yes"), r"forbid_unsafe must be a bool"),
        (lambda: hat_weights(0.0, [0.0, 1.0], -1.0), r"std must be .* >= 0, got -1.0"),
        (lambda: hat_weights(0.0, [1.0, 0.0], 0.1), r"nodes must be a strictly increasing"),
        (lambda: gpi.solve(sim.course(), tol=0), r"tol must be a finite number in \(0, 1\), got 0"),
        (lambda: gpi.solve(sim.course(), max_iters=0), r"max_iters must be an int >= 1, got 0"),
        (lambda: gpi.solve(sim.course(), eval_sweeps=0), r"eval_sweeps must be .* got 0"),
        (lambda: gpi.solve(sim.course(), backend="gpu"), r"backend must be .* got 'gpu'"),
        (
            lambda: gpi.solve(sim.course(), gamma=2),
            r"gamma must be a finite number in \(0, 1\), got 2",
        ),
    ],
)
def test_bad_parameters_raise_value_error(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_unknown_keyword_is_a_type_error():
    with pytest.raises(TypeError, match="bogus"):
        gpi.build(sim.course(), gpi.Grid.small(), bogus=1)


def test_banded_spreads_of_the_ray_blocks_rebuild_the_dense_ones_bit_for_bit():
    from gpi.distributed import _from_band, _to_band

    rng = np.random.default_rng(7)
    dense = rng.random((2, 3, 17, 17)).astype(np.float32)
    dense[dense < 0.7] = 0.0
    dense[0, 0, 4] = 0.0  # an all-zero row
    index, values = _to_band(dense)
    assert index.shape[-1] == int((dense != 0).sum(axis=-1).max()) < 17
    np.testing.assert_array_equal(_from_band(index, values, 17), dense)
