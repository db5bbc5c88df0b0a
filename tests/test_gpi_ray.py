"""The Ray backend of gpi.solve equals the single-process solve (local Ray, two-node cluster)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from _gpi import DirectActor

import gpi
import sim
from gpi.distributed import HeadingBlock, RayEngine, split_headings
from gpi.sweeps import iterate


def test_split_headings_cover_the_axis():
    ranges = split_headings(24, 5)
    assert ranges[0][0] == 0 and ranges[-1][1] == 24
    assert all(a[1] == b[0] for a, b in itertools.pairwise(ranges))
    assert split_headings(3, 5) == [(0, 1), (1, 2), (2, 3)]
    with pytest.raises(ValueError, match="workers must be an int >= 1, got 0"):
        split_headings(10, 0)


def test_heading_blocks_run_the_single_process_iterates():
    # without Ray: the actor class itself on the engine's exact schedule, three blocks
    scenario = sim.course()
    grid = gpi.Grid.small()
    params = gpi.Parameters()
    blocks = [HeadingBlock(scenario, grid, params, a, b) for a, b in split_headings(12, 3)]
    engine = RayEngine([DirectActor(b) for b in blocks], scenario.period, get=lambda x: x)
    info = iterate(engine, tol=1e-12, max_iters=2, eval_sweeps=2)
    values, actions = engine.solution()
    mdp = gpi.build(scenario, grid, params)
    v, a, result = gpi.solve_mdp(mdp, tol=1e-12, max_iters=2, eval_sweeps=2)
    assert info["residuals"] == pytest.approx(result.residuals, rel=1e-5)
    np.testing.assert_allclose(values, v, rtol=1e-6, atol=1e-6 * v.max())
    assert np.mean(actions == a) > 0.999


def _compare(distributed, scenario, grid, **options):
    local = gpi.solve(scenario, grid, progress=False, **options)
    res = distributed.result
    assert res.backend == "ray" and res.success
    assert res.nit == local.result.nit
    assert len(res.worker_peak_rss_mb) == res.workers
    np.testing.assert_allclose(
        distributed.values, local.values, rtol=1e-6, atol=1e-6 * local.values.max()
    )
    assert np.mean(distributed.actions == local.actions) > 0.999
    x = np.array([1.5, 0.0, np.pi / 2])
    np.testing.assert_allclose(distributed(0, x), local(0, x))


@pytest.mark.ray
def test_ray_backend_equals_single_process():
    import ray

    scenario = sim.course()
    grid = gpi.Grid.small()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        with pytest.raises(ValueError, match="workers must be <= the 2 CPUs"):
            gpi.solve(scenario, grid, backend="ray", workers=3, progress=False)
        distributed = gpi.solve(
            scenario, grid, tol=1e-5, eval_sweeps=2, backend="ray", workers=2, progress=False
        )
    finally:
        ray.shutdown()
    assert distributed.result.workers == 2
    _compare(distributed, scenario, grid, tol=1e-5, eval_sweeps=2)


@pytest.mark.ray
def test_two_node_cluster_solve_equals_single_process(monkeypatch):
    import ray
    from ray.cluster_utils import Cluster

    cluster = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": 1, "include_dashboard": False},
    )
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        # gpi starts Ray only through sim.lab.parallel.init_ray, which reads RAY_ADDRESS
        monkeypatch.setenv("RAY_ADDRESS", cluster.address)
        scenario = sim.course()
        grid = gpi.Grid.small()
        distributed = gpi.solve(scenario, grid, tol=1e-5, backend="ray", workers=2, progress=False)
        assert len(ray.nodes()) == 2
    finally:
        ray.shutdown()
        cluster.shutdown()
    assert distributed.result.workers == 2
    _compare(distributed, scenario, grid, tol=1e-5)
