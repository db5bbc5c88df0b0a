"""GPI on a reference that is not periodic: finite-horizon backward induction (gpi.backward)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from _gpi import open_scenario

import gpi
import sim
from gpi.mdp import costs, spreads

TINY = gpi.Grid(n_x=5, n_y=4, n_theta=6, n_v=2, n_w=3, extent=1.5, concentration=1.0)


def _dense_slices(scenario, grid, params, refs):
    """Per slice: the dense transition matrix of every control and the stage costs,
    materialised from the separable spreads (Kronecker products), float64."""
    heading, x, y = spreads(scenario, grid, params, refs)
    state_cost, control_cost, forbidden, _ = costs(scenario, grid, params, refs[:-1])
    n_xy = grid.n_x * grid.n_y
    out = []
    for t in range(len(refs) - 1):
        mats, cost = [], []
        for a in range(grid.n_controls):
            iv, iw = divmod(a, grid.n_w)
            pos = sp.block_diag([sp.kron(x[t, k, iv], y[t, k, iv]) for k in range(grid.n_theta)])
            head = sp.kron(heading[t, iw], sp.identity(n_xy))
            mats.append((pos @ head).toarray().astype(np.float64))
            c = state_cost[t].astype(np.float64) + control_cost[iv, iw]
            if forbidden is not None:
                c = np.where(forbidden[t, iv], np.inf, c)
            cost.append(c)
        out.append((mats, np.stack(cost, axis=1)))
    return out


def test_backward_induction_equals_the_materialised_finite_horizon_dp():
    scenario = open_scenario()
    params = gpi.Parameters(gamma=0.9, collision_cost=5.0)
    policy = gpi.solve(scenario, TINY, params, tol=1e-7, max_iters=2000, progress=False)
    assert policy.n_t == scenario.steps + 1 and not policy.periodic
    values = policy.values.reshape(policy.n_t, -1).astype(np.float64)
    actions = policy.actions.reshape(policy.n_t, -1)
    refs = scenario.references(np.arange(scenario.steps + 1))

    # terminal slice: the reference held at r_T, solved exactly (dense policy iteration)
    (mats, cost) = _dense_slices(scenario, TINY, params, np.stack([refs[-1], refs[-1]]))[0]
    n = cost.shape[0]
    pol = np.where(np.isfinite(cost), cost, np.inf).argmin(axis=1)
    for _ in range(100):
        pp = np.stack([mats[a][s] for s, a in enumerate(pol)])
        v_term = np.linalg.solve(np.eye(n) - params.gamma * pp, cost[np.arange(n), pol])
        q = cost + params.gamma * np.stack([m @ v_term for m in mats], axis=1)
        new = q.argmin(axis=1)
        if np.all(q[np.arange(n), new] >= q[np.arange(n), pol] - 1e-12):
            break
        pol = new
    np.testing.assert_allclose(values[-1], v_term, rtol=1e-5, atol=1e-5 * v_term.max())

    # every step: V_t = min_u c_t(., u) + gamma P_t(u) V_{t+1}, from the computed V_{t+1}
    dense = _dense_slices(scenario, TINY, params, refs)
    for t in range(scenario.steps - 1, -1, -1):
        mats, cost = dense[t]
        q = cost + params.gamma * np.stack([m @ values[t + 1] for m in mats], axis=1)
        np.testing.assert_allclose(values[t], q.min(axis=1), rtol=2e-6, atol=1e-5)
        chosen = q[np.arange(n), actions[t]]
        np.testing.assert_allclose(chosen, q.min(axis=1), rtol=1e-5, atol=1e-5)


def test_policy_on_an_open_path_tracks_safely_and_reproducibly():
    scenario = open_scenario(steps=30)
    policy = gpi.solve(scenario, gpi.Grid.small(), progress=False)
    assert policy.result.horizon == "finite" and policy.result.nsweeps >= 2
    first = sim.simulate(policy, scenario, seed=3)
    again = sim.simulate(policy, scenario, seed=3)
    np.testing.assert_array_equal(first.states, again.states)
    assert first.collisions == 0
    # it tracks: far better than standing still at x0
    still = np.linalg.norm(scenario.x0[:2] - scenario.references(np.arange(1, 31))[:, :2], axis=1)
    assert first.error_trans < 0.5 * still.sum()


def test_finite_policy_file_round_trip_and_steps_in_the_fingerprint(tmp_path):
    scenario = open_scenario(steps=8)
    policy = gpi.solve(scenario, TINY, progress=False)
    path = policy.save(tmp_path / "open.npz")
    loaded = gpi.Policy.load(path, scenario)
    np.testing.assert_array_equal(loaded.values, policy.values)
    x = scenario.x0
    for k in (0, 7):
        np.testing.assert_array_equal(loaded(k, x), policy(k, x))
    for k in (8, 12):  # past the last step it decides at: refused, not its terminal slice
        with pytest.raises(ValueError, match=r"k must be <= 7: the policy was solved for a run"):
            loaded(k, x)
    longer = scenario.replace(steps=9)
    assert gpi.mdp_fingerprint(longer) != gpi.mdp_fingerprint(scenario)
    with pytest.raises(gpi.ScenarioMismatchError):
        gpi.Policy.load(path, longer)


def test_periodic_fingerprint_ignores_steps_as_before():
    course = sim.course()
    assert gpi.mdp_fingerprint(course) == gpi.mdp_fingerprint(course.replace(steps=100))


def test_finite_horizon_refuses_ray_and_bad_scenarios():
    with pytest.raises(ValueError, match="backend='ray'"):
        gpi.solve(open_scenario(), TINY, backend="ray", progress=False)
    with pytest.raises(TypeError, match="scenario must be a sim.Scenario"):
        gpi.solve("course", TINY)
