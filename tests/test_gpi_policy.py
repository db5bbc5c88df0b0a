"""Tests of gpi.Policy: interpolation, the controller, save and load."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gpi
import sim


@pytest.fixture(scope="module")
def scenario():
    return sim.course()


@pytest.fixture(scope="module")
def policy(scenario):
    return gpi.solve(scenario, gpi.Grid.small(), progress=False)


def test_interpolation_is_exact_at_nodes_and_linear_between(policy):
    grid = policy.grid
    values = policy.values[7]
    rng = np.random.default_rng(0)
    k, i, j = rng.integers(grid.n_theta), rng.integers(grid.n_x - 1), rng.integers(grid.n_y - 1)
    xn, yn, thn = grid.x_nodes, grid.y_nodes, grid.theta_nodes
    at_node = gpi.interpolate(values, grid, np.array([xn[i], yn[j], thn[k]]))
    assert at_node == pytest.approx(float(values[k, i, j]), rel=1e-6)
    mid = np.array([(xn[i] + xn[i + 1]) / 2, yn[j], thn[k]])
    expected = (float(values[k, i, j]) + float(values[k, i + 1, j])) / 2
    assert gpi.interpolate(values, grid, mid) == pytest.approx(expected, rel=1e-6)
    # the heading wraps: eth and eth + 2 pi interpolate alike, also between the last node and pi
    e = np.array([0.1, -0.2, np.pi - 0.05])
    assert gpi.interpolate(values, grid, e) == pytest.approx(
        gpi.interpolate(values, grid, e - [0, 0, 2 * np.pi]), rel=1e-9
    )
    between = gpi.interpolate(values, grid, np.array([xn[i], yn[j], np.pi]))
    assert between == pytest.approx(float(values[0, i, j]), rel=1e-6)


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 500),
    st.floats(-3, 3),
    st.floats(-3, 3),
    st.floats(-10, 10),
    st.booleans(),
)
def test_policy_returns_controls_in_range(policy, scenario, k, px, py, th, lookahead):
    policy.lookahead = lookahead
    try:
        u = policy(k, np.array([px, py, th]))
    finally:
        policy.lookahead = True
    assert u.shape == (2,) and np.all(np.isfinite(u))
    assert scenario.v_range[0] <= u[0] <= scenario.v_range[1]
    assert scenario.w_range[0] <= u[1] <= scenario.w_range[1]


def test_lookahead_rejects_unsafe_predictions(policy, scenario):
    # heading straight at obstacle C1 from 0.25 m outside its edge: full speed would enter
    x = np.array([1.0, 2.0 - 0.5 - 0.25, np.pi / 2])
    u = policy(57, x)
    nxt = sim.step(x, u, scenario.dt)
    assert scenario.clearance(nxt[:2]) >= policy.safety_margin


def test_policy_tracks_the_course_without_collisions(policy, scenario):
    # even the small grid beats the starter P controller by far and stays out of obstacles
    res = sim.simulate(policy, scenario, seed=3)
    baseline = sim.simulate(sim.PController(scenario), scenario, seed=3)
    assert res.collisions == 0 and res.clipped == 0
    assert res.error_trans < 0.25 * baseline.error_trans


def test_lookahead_beats_nearest_node_lookup(policy, scenario):
    res = sim.simulate(policy, scenario, seed=1)
    table = gpi.Policy(
        scenario, policy.grid, policy.params, policy.values, policy.actions, lookahead=False
    )
    assert sim.simulate(table, scenario, seed=1).error_trans > res.error_trans


def test_save_load_round_trip(policy, scenario, tmp_path):
    path = policy.save(tmp_path / "policy.npz")
    loaded = gpi.Policy.load(path, scenario)
    np.testing.assert_array_equal(loaded.values, policy.values)
    np.testing.assert_array_equal(loaded.actions, policy.actions)
    assert loaded.grid == policy.grid and loaded.params == policy.params
    assert loaded.result.nit == policy.result.nit and loaded.result.success
    rng = np.random.default_rng(5)
    for k in rng.integers(0, 240, 10):
        x = np.array([*rng.uniform(-2.5, 2.5, 2), rng.uniform(-np.pi, np.pi)])
        np.testing.assert_array_equal(loaded(int(k), x), policy(int(k), x))
    assert gpi.Policy.load(path, scenario, lookahead=False).lookahead is False


def test_save_adds_the_npz_suffix(policy, scenario, tmp_path):
    path = policy.save(tmp_path / "cache" / "p")
    assert path.name == "p.npz" and path.exists()


def test_load_rejects_another_scenario(policy, scenario, tmp_path):
    path = policy.save(tmp_path / "policy.npz")
    other = scenario.replace(noise_std=(0.05, 0.05, 0.004))
    with pytest.raises(gpi.ScenarioMismatchError, match="fingerprint") as info:
        gpi.Policy.load(path, other)
    assert isinstance(info.value, ValueError)


def test_load_rejects_corrupt_files(policy, scenario, tmp_path):
    good = policy.save(tmp_path / "good.npz").read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good[: len(good) // 2])
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    other = tmp_path / "other.npz"
    np.savez(other, values=np.zeros(3))
    for path, match in (
        (truncated, "not a readable gpi policy"),
        (garbage, "not a readable gpi policy"),
        (other, "not a readable gpi policy"),
        (tmp_path / "missing.npz", "no policy file"),
    ):
        with pytest.raises(gpi.PolicyFileError, match=match):
            gpi.Policy.load(path, scenario)


def test_load_rejects_inconsistent_contents(policy, scenario, tmp_path):
    path = policy.save(tmp_path / "policy.npz")
    with np.load(path) as data:
        meta = str(data["meta"])
        values = data["values"]
    bad = tmp_path / "bad.npz"
    np.savez(bad, values=values[:, :2], actions=policy.actions, meta=np.array(meta))
    with pytest.raises(gpi.PolicyFileError, match="inconsistent"):
        gpi.Policy.load(bad, scenario)
    np.savez(bad, values=values, actions=policy.actions, meta=np.array('{"format": "other"}'))
    with pytest.raises(gpi.PolicyFileError, match="not a gpi policy"):
        gpi.Policy.load(bad, scenario)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"candidates": (1, 5)}, r"candidates must be two ints >= 2, got \(1, 5\)"),
        ({"safety_margin": -0.1}, r"safety_margin must be a finite number >= 0, got -0.1"),
    ],
)
def test_bad_policy_options_raise(policy, scenario, kwargs, match):
    with pytest.raises(ValueError, match=match):
        gpi.Policy(scenario, policy.grid, policy.params, policy.values, policy.actions, **kwargs)


def test_bad_state_raises(policy):
    with pytest.raises(ValueError, match="x must be 3 finite numbers"):
        policy(0, np.array([0.0, np.nan, 0.0]))


def test_solve_cached_solves_once_then_loads(scenario, tmp_path):
    small = gpi.Grid.small()
    first, path, loaded = gpi.solve_cached(scenario, small, cache_dir=tmp_path, progress=False)
    assert not loaded and path.exists() and path.parent == tmp_path
    again, path2, loaded2 = gpi.solve_cached(scenario, small, cache_dir=tmp_path, progress=False)
    assert loaded2 and path2 == path
    np.testing.assert_array_equal(again.values, first.values)
    # other settings get another file, and the settings do not clash
    other = gpi.cache_path(scenario, small, gpi.Parameters(gamma=0.9), tmp_path)
    assert other != path
    assert gpi.cache_path(scenario.replace(dt=0.4), small, None, tmp_path) != path


def test_solve_cached_never_overwrites_a_given_file(scenario, tmp_path):
    bad = tmp_path / "mine.npz"
    bad.write_bytes(b"not a policy")
    with pytest.raises(gpi.PolicyFileError):
        gpi.solve_cached(scenario, gpi.Grid.small(), path=bad, progress=False)
    assert bad.read_bytes() == b"not a policy"


def test_lookahead_scores_match_their_definition(policy, scenario):
    grid, params = policy.grid, policy.params
    args = (scenario, grid, params, policy.values, policy.actions)
    x, k = np.array([0.4, -1.1, 0.3]), 42
    controls = np.array([[0.0, 0.0], [0.5, -0.4], [1.0, 1.0], [0.3, 0.7]])
    R, Q = np.array(params.R), np.array(params.Q)

    def error(t, state):
        r = scenario.references(t % scenario.period)
        return np.array([state[0] - r[0], state[1] - r[1], sim.wrap_angle(state[2] - r[2])])

    def value(t, state, offset=(0.0, 0.0)):
        e = np.add(error(t, state), [*offset, 0.0])
        return float(gpi.interpolate(policy.values[t % policy.n_t], grid, e))

    one = gpi.Policy(*args, horizon=1, quadrature=1)
    three = gpi.Policy(*args, horizon=1, quadrature=3)
    two = gpi.Policy(*args, horizon=2, quadrature=1)
    sx, sy, _ = scenario.noise_std
    nodes, weights = np.sqrt(3.0) * np.array([-1.0, 0.0, 1.0]), np.array([1, 4, 1]) / 6
    grid_v, grid_w = grid.control_values(scenario.v_range, scenario.w_range)
    for u, s1, s3, s2 in zip(
        controls,
        one.lookahead_values(k, x, controls),
        three.lookahead_values(k, x, controls),
        two.lookahead_values(k, x, controls),
        strict=True,
    ):
        x1 = sim.step(x, u, scenario.dt)
        assert s1 == pytest.approx(u @ R @ u + params.gamma * value(k + 1, x1), rel=1e-6)
        expected = sum(
            wi * wj * value(k + 1, x1, (sx * ni, sy * nj))
            for ni, wi in zip(nodes, weights, strict=True)
            for nj, wj in zip(nodes, weights, strict=True)
        )
        assert s3 == pytest.approx(u @ R @ u + params.gamma * expected, rel=1e-6)
        e1 = error(k + 1, x1)
        stage = e1[:2] @ Q @ e1[:2] + params.q * (1 - np.cos(e1[2])) ** 2
        stage += params.collision_cost * (scenario.clearance(x1[:2]) < params.safety_margin)
        best = min(
            np.array([v, w]) @ R @ np.array([v, w])
            + params.gamma * value(k + 2, x2 := sim.step(x1, np.array([v, w]), scenario.dt))
            + params.collision_cost * (scenario.clearance(x2[:2]) < two.safety_margin)
            for v in grid_v
            for w in grid_w
        )
        assert s2 == pytest.approx(u @ R @ u + params.gamma * (stage + best), rel=1e-6)


def test_the_two_step_lookahead_picks_the_best_pruned_candidate(policy, scenario):
    args = (scenario, policy.grid, policy.params, policy.values, policy.actions)
    full = gpi.Policy(*args, horizon=2, prune=10_000)  # every safe candidate re-scored
    x, k = np.array([-0.5, 1.5, -2.0]), 17
    u = full(k, x)
    scores = full.lookahead_values(k, x, full.candidate_controls)
    nxt = sim.step(x, full.candidate_controls, scenario.dt)
    scores[scenario.clearance(nxt[:, :2]) < full.safety_margin] = np.inf
    np.testing.assert_array_equal(u, full.candidate_controls[scores.argmin()])
    assert full.step_info()["value"] == pytest.approx(scores.min())
