"""The GPI with moving obstacles: backward induction, each slice against its step's discs."""

from __future__ import annotations

import numpy as np
import pytest

import gpi
import sim
from gpi.fingerprint import mdp_fingerprint
from gpi.mdp import costs


def _crossing(steps: int = 30) -> sim.Scenario:
    walker = sim.MovingObstacle(0.3, sim.LinearPath((-2.5, 0.3), (0.4, 0.05), bounce=True))
    return sim.course().replace(moving_obstacles=[walker], steps=steps, name="gpi-moving")


def test_each_slices_unsafe_nodes_are_against_the_discs_at_its_step():
    sc = _crossing()
    grid, params = gpi.Grid.small(), gpi.Parameters()
    refs = sc.references(np.arange(10))
    steps = np.arange(3, 13)
    _, _, _, unsafe = costs(sc, grid, params, refs, steps=steps)
    margin = params.margin(sc.noise_std)
    ex, ey = np.meshgrid(grid.x_nodes, grid.y_nodes, indexing="ij")
    for i, k in enumerate(steps):
        p = np.stack([refs[i, 0] + ex, refs[i, 1] + ey], axis=-1)
        np.testing.assert_array_equal(unsafe[i], sc.clearance(p, k=int(k)) < margin)
    _, _, _, static = costs(sc.replace(moving_obstacles=[]), grid, params, refs)
    assert (unsafe & ~static).any()  # the moving disc makes nodes unsafe
    with pytest.raises(ValueError, match="steps must give the step"):
        costs(sc, grid, params, refs)


def test_solve_is_backward_induction_over_the_run_even_on_a_periodic_reference():
    sc = _crossing()
    assert sc.period is not None
    policy = gpi.solve(sc, gpi.Grid.small(), progress=False)
    assert not policy.periodic and policy.n_t == sc.steps + 1
    assert policy.result["horizon"] == "finite"
    result = sim.simulate(policy, sc, seed=0)
    assert np.all(np.isfinite(result.controls))
    # the policy's clearance diagnostic is the next position's, against the disc at k + 1
    policy(5, result.states[5])
    u = policy(5, result.states[5])
    nxt = sim.step(result.states[5], u, sc.dt)
    assert policy.step_info()["clearance"] == pytest.approx(float(sc.clearance(nxt[:2], k=6)))
    with pytest.raises(ValueError, match="backward sweep"):
        gpi.solve(sc, gpi.Grid.small(), progress=False, backend="ray")
    with pytest.raises(ValueError, match="cannot hold"):
        gpi.build(sc, gpi.Grid.small())


def test_the_fingerprint_and_cache_cover_the_moving_obstacles(tmp_path):
    sc = _crossing()
    static = sc.replace(moving_obstacles=[])
    faster = sc.replace(
        moving_obstacles=[
            sim.MovingObstacle(0.3, sim.LinearPath((-2.5, 0.3), (0.45, 0.05), bounce=True))
        ]
    )
    prints = {mdp_fingerprint(s) for s in (sc, static, faster)}
    assert len(prints) == 3
    assert gpi.cache_key(sc, gpi.Grid.small()) != gpi.cache_key(static, gpi.Grid.small())
    policy, path, loaded = gpi.solve_cached(
        sc, gpi.Grid.small(), cache_dir=tmp_path, progress=False
    )
    assert not loaded and path is not None
    again, path2, loaded2 = gpi.solve_cached(
        sc, gpi.Grid.small(), cache_dir=tmp_path, progress=False
    )
    assert loaded2 and path2 == path
    np.testing.assert_array_equal(again.actions, policy.actions)
    with pytest.raises(gpi.ScenarioMismatchError):
        gpi.Policy.load(path, static)
