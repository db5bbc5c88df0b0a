"""The Ray backend of gpi.solve equals the single-process solve (run on a local Ray)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import gpi
import sim
from gpi.distributed import SliceBlock, split_blocks


def test_split_blocks_cover_the_slices():
    blocks = split_blocks(100, 3)
    assert blocks[0][0] == 0 and blocks[-1][1] == 100
    assert all(a[1] == b[0] for a, b in itertools.pairwise(blocks))
    assert split_blocks(2, 5) == [(0, 1), (1, 2)]
    with pytest.raises(ValueError, match="workers must be an int >= 1, got 0"):
        split_blocks(10, 0)


def test_blocks_chained_by_boundaries_equal_the_single_process_sweep():
    # without Ray: the actor class itself, two blocks passing only their first slices
    scenario = sim.course()
    grid = gpi.Grid.small()
    params = gpi.Parameters()
    blocks = [SliceBlock(scenario, grid, params, a, b) for a, b in split_blocks(100, 2)]
    first = blocks[0].first_values()
    for _ in range(2):
        boundary = first
        for block in reversed(blocks):
            boundary = block.greedy_sweep(boundary)
        first = boundary
    values = np.concatenate([b.values for b in blocks])
    mdp = gpi.build(scenario, grid, params)
    v, _, _ = gpi.solve_mdp(mdp, tol=1e-12, max_iters=2)
    np.testing.assert_allclose(values, v, rtol=1e-6, atol=1e-6 * v.max())


@pytest.mark.ray
def test_ray_backend_equals_single_process():
    import ray

    scenario = sim.course()
    grid = gpi.Grid.small()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        distributed = gpi.solve(
            scenario, grid, tol=1e-5, eval_sweeps=2, backend="ray", workers=2, progress=False
        )
    finally:
        ray.shutdown()
    local = gpi.solve(scenario, grid, tol=1e-5, eval_sweeps=2, progress=False)
    res = distributed.result
    assert res.backend == "ray" and res.workers == 2 and res.success
    assert res.nit == local.result.nit
    np.testing.assert_allclose(
        distributed.values, local.values, rtol=1e-6, atol=1e-6 * local.values.max()
    )
    assert np.mean(distributed.actions == local.actions) > 0.999
    x = np.array([1.5, 0.0, np.pi / 2])
    np.testing.assert_allclose(distributed(0, x), local(0, x))
