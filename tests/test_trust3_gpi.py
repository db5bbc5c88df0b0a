"""gpi: what a policy file mismatch names, bit-exact heading splits (and Ray), the checks of
``workers`` and ``progress``, the size limits, and the one path rule of save and load."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from _gpi import DirectActor, open_scenario
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gpi
import sim
from gpi.distributed import HeadingBlock, RayEngine, split_headings
from gpi.mdp import MAX_SOLVE_BYTES, check_solve_size, solve_bytes
from gpi.policy import MAX_CANDIDATES
from gpi.sweeps import SliceData, expected_next, iterate

TINY = gpi.Grid(n_x=5, n_y=4, n_theta=6, n_v=2, n_w=3, extent=1.5, concentration=1.0)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def course_policy() -> gpi.Policy:
    return gpi.solve(sim.make_scenario("course", steps=20), TINY, progress=False)


# ------------------------------------------------------------ 1. what a mismatch names


@pytest.mark.parametrize(
    "make",
    [
        pytest.param(open_scenario, id="open-path"),
        pytest.param(lambda steps: sim.make_scenario("crossing", steps=steps), id="moving-disc"),
    ],
)
def test_a_finite_horizon_policy_for_other_steps_names_both_step_counts(tmp_path, make):
    path = gpi.solve(make(5), TINY, progress=False).save(tmp_path / "p")
    assert gpi.Policy.load(path, make(5)).n_t == 6
    with pytest.raises(gpi.ScenarioMismatchError) as info:
        gpi.Policy.load(path, make(8))
    message = str(info.value)
    assert "only steps differs: the file was solved for a run of 5 steps" in message
    assert "the scenario has steps=8" in message
    assert "obstacles, bounds, dt" not in message


def test_a_periodic_policy_drives_other_steps_and_a_real_difference_is_not_called_steps(
    tmp_path, course_policy
):
    path = course_policy.save(tmp_path / "course")
    course = sim.make_scenario("course", steps=20)
    loaded = gpi.Policy.load(path, course.replace(steps=35, name="other"))
    assert np.array_equal(loaded.values, course_policy.values)
    with pytest.raises(gpi.ScenarioMismatchError) as info:
        gpi.Policy.load(path, course.replace(dt=course.dt * 2))
    message = str(info.value)
    assert "only steps differs" not in message
    assert "its reference over one period, period, obstacles, bounds, dt" in message
    # a finite-horizon file that differs in more than the steps is not called a steps change
    finite = gpi.solve(open_scenario(5), TINY, progress=False).save(tmp_path / "open")
    with pytest.raises(gpi.ScenarioMismatchError) as info:
        gpi.Policy.load(finite, open_scenario(8).replace(noise_std=(0.2, 0.05, 0.2)))
    assert "only steps differs" not in str(info.value)
    assert "the file holds 6 time slices, this scenario has 9" in str(info.value)


# ------------------------------------------------------------ 2. heading splits, bit for bit


@pytest.mark.parametrize("workers", [2, 3, 5])
def test_heading_blocks_give_the_single_process_solve_bit_for_bit(workers):
    scenario = sim.make_scenario("course", steps=20)
    grid, params = gpi.Grid.small(), gpi.Parameters()
    ranges = split_headings(grid.n_theta, workers)
    blocks = [HeadingBlock(scenario, grid, params, a, b) for a, b in ranges]
    engine = RayEngine([DirectActor(b) for b in blocks], scenario.period, get=lambda x: x)
    info = iterate(engine, tol=1e-4, max_iters=200, eval_sweeps=2)
    values, actions = engine.solution()
    local = gpi.solve(scenario, grid, params, eval_sweeps=2, progress=False)
    assert info["residuals"] == local.result.residuals
    assert np.array_equal(values.reshape(local.values.shape), local.values)
    assert np.array_equal(actions.reshape(local.actions.shape), local.actions)


def test_a_backup_of_a_heading_range_is_the_rows_of_the_whole_backup():
    grid = gpi.Grid.small()
    mdp = gpi.build(sim.course(), grid)
    t, n_xy = 7, grid.n_x * grid.n_y
    whole = SliceData(
        mdp.heading_spread[t],
        mdp.x_spread[t],
        mdp.y_spread_t[t],
        mdp.state_cost[t],
        mdp.control_cost,
        mdp.forbidden[t],
    )
    v_next = np.random.default_rng(0).uniform(0, 150, grid.states_per_slice).astype(np.float32)
    full = expected_next(whole, v_next, 0.95)
    for a, b in [(0, 1), (0, 6), (6, 12), (3, 10)]:
        part = SliceData(
            mdp.heading_spread[t],
            mdp.x_spread[t, a:b],
            mdp.y_spread_t[t, a:b],
            mdp.state_cost[t, a * n_xy : b * n_xy],
            mdp.control_cost,
            mdp.forbidden[t][:, a * n_xy : b * n_xy],
            first=a,
        )
        assert np.array_equal(expected_next(part, v_next, 0.95), full[a:b])


@pytest.mark.ray
def test_ray_backend_is_bit_exact_on_the_small_grid():
    import ray

    scenario = sim.make_scenario("course", steps=20)
    grid = gpi.Grid.small()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        distributed = gpi.solve(scenario, grid, backend="ray", workers=2, progress=False)
    finally:
        ray.shutdown()
    local = gpi.solve(scenario, grid, progress=False)
    assert distributed.result.backend == "ray" and distributed.result.workers == 2
    assert np.array_equal(distributed.values, local.values)
    assert np.array_equal(distributed.actions, local.actions)
    assert distributed.result.residuals == local.result.residuals


# ------------------------------------------------------------ 3. workers and progress


@pytest.mark.parametrize(
    ("value", "error"),
    [
        ("abc", TypeError),
        (2.5, TypeError),
        (None, TypeError),
        (True, TypeError),
        (-5, ValueError),
        (0, ValueError),
    ],
)
@pytest.mark.parametrize("scenario", [sim.course(), open_scenario()], ids=["cyclic", "finite"])
def test_a_bad_workers_is_refused_with_every_backend(value, error, scenario):
    with pytest.raises(error, match=rf"workers must be an int >= 1, got {value!r}"):
        gpi.solve(scenario, TINY, workers=value, progress=False)


@pytest.mark.parametrize("value", ["no", 1, 0, None, "False"])
def test_a_progress_that_is_not_a_bool_is_refused(value, capsys):
    for scenario in (sim.course(), open_scenario()):
        with pytest.raises(TypeError, match=rf"progress must be a bool, got {value!r}"):
            gpi.solve(scenario, TINY, progress=value)
    with pytest.raises(TypeError, match=rf"progress must be a bool, got {value!r}"):
        gpi.solve_mdp(gpi.build(sim.course(), TINY), progress=value)
    assert capsys.readouterr().err == ""  # refused before any bar was shown


@pytest.mark.parametrize("workers", [1, 2, 7, np.int64(3)])
def test_valid_workers_and_progress_are_still_accepted_by_the_numpy_backend(workers):
    policy = gpi.solve(sim.course(), TINY, workers=workers, progress=np.False_)
    assert policy.result.backend == "numpy" and policy.result.workers == 1


# ------------------------------------------------------------ 4. size limits


def test_a_grid_beyond_the_solve_limit_is_refused_before_anything_is_allocated():
    huge = gpi.Grid(n_x=2001, n_y=2001)
    for call in (lambda: gpi.solve(sim.course(), huge), lambda: gpi.build(sim.course(), huge)):
        with pytest.raises(ValueError) as info:
            call()
        message = str(info.value)
        assert "grid is too large: grid 2001 x 2001 x 24" in message
        assert "100 time slices" in message and "720.7 GiB" in message
        assert "MAX_SOLVE_BYTES = 64 GiB" in message and "Grid(n_x=2001" in message
    # the finite horizon counts the run's steps: the default grid admits about 400,000
    with pytest.raises(ValueError, match=r"with 6 x 11 controls and 500001 time slices"):
        gpi.solve(open_scenario(500_000), gpi.Grid.default())


def test_the_documented_grids_stay_within_the_limit():
    fine_u = gpi.Grid(n_x=41, n_y=41, n_theta=48, n_v=11, n_w=21)  # benchmarks' largest
    for grid in (gpi.Grid.small(), gpi.Grid.default(), fine_u):
        need = check_solve_size(grid, 100)
        assert need == solve_bytes(grid, 100) < MAX_SOLVE_BYTES
    assert solve_bytes(fine_u, 100) < 1.2e9
    assert check_solve_size(gpi.Grid.default(), 240 + 1, finite=True) < 1e8
    with pytest.raises(ValueError, match=r"n_t must be an int >= 1, got 0"):
        solve_bytes(gpi.Grid.default(), 0)


def test_solve_bytes_bounds_what_a_solve_allocates():
    import tracemalloc

    tracemalloc.start()
    try:
        gpi.solve(sim.course(), gpi.Grid.small(), progress=False)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    estimate = solve_bytes(gpi.Grid.small(), 100)
    assert 0.7 * estimate < peak < 1.3 * estimate


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS is Linux's")
def test_memory_the_machine_cannot_give_is_a_memory_error_naming_the_grid():
    code = textwrap.dedent(
        """
        import resource
        import gpi, sim
        resource.setrlimit(resource.RLIMIT_AS, (3_000_000_000, 3_000_000_000))
        try:
            gpi.solve(sim.course(), gpi.Grid(n_x=201, n_y=201), progress=False)
        except MemoryError as exc:
            print("MemoryError:", exc)
        """
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert "MemoryError: out of memory solving on grid 201 x 201 x 24" in out.stdout
    assert "the solve needs about 7.27 GiB (gpi.mdp.solve_bytes)" in out.stdout


def test_candidates_beyond_the_limit_are_refused(tmp_path, course_policy):
    path = course_policy.save(tmp_path / "course")
    course = sim.make_scenario("course", steps=20)
    with pytest.raises(ValueError) as info:
        gpi.Policy.load(path, course, candidates=(100000, 100000))
    assert "candidates must be two ints >= 2 whose product is at most MAX_CANDIDATES" in str(
        info.value
    )
    assert "got (100000, 100000): 10,000,000,000 candidate controls" in str(info.value)
    with pytest.raises(ValueError, match=r"got \(100, 101\): 10,100 candidate controls"):
        gpi.Policy.load(path, course, candidates=(100, 101))
    p = course_policy
    with pytest.raises(ValueError, match=r"MAX_CANDIDATES = 10,000"):
        gpi.Policy(course, p.grid, p.params, p.values, p.actions, candidates=[2, 5001])
    assert MAX_CANDIDATES == 10_000
    wide = gpi.Policy.load(path, course, candidates=(100, 100))
    assert wide.candidate_controls.shape == (10_000, 2)
    assert wide(0, course.x0).shape == (2,)


# ------------------------------------------------------------ 5. one path rule


@pytest.mark.parametrize(
    ("name", "written"),
    [
        ("a", "a.npz"),
        ("a.npz", "a.npz"),
        ("a.NPZ", "a.NPZ.npz"),
        ("b.txt", "b.txt.npz"),
        ("c.d.e", "c.d.e.npz"),
    ],
)
def test_load_reads_what_save_wrote(tmp_path, course_policy, name, written):
    course = sim.make_scenario("course", steps=20)
    for path in (str(tmp_path / name), tmp_path / name):
        out = course_policy.save(path)
        assert out == tmp_path / written == gpi.cache.policy_path(path)
        back = gpi.Policy.load(path, course)
        assert np.array_equal(back.values, course_policy.values)
        assert np.array_equal(back.actions, course_policy.actions)
    assert sorted(p.name for p in tmp_path.iterdir()) == [written]


def test_solve_cached_and_load_share_the_rule(tmp_path):
    course = sim.make_scenario("course", steps=20)
    policy, path, loaded = gpi.solve_cached(course, TINY, path=tmp_path / "x.NPZ", progress=False)
    assert path == tmp_path / "x.NPZ.npz" and not loaded
    again, _, loaded = gpi.solve_cached(course, TINY, path=tmp_path / "x.NPZ", progress=False)
    assert loaded and np.array_equal(again.values, policy.values)
    assert np.array_equal(gpi.Policy.load(tmp_path / "x.NPZ", course).values, policy.values)


def test_a_missing_file_names_the_path_the_rule_gave(tmp_path):
    with pytest.raises(gpi.PolicyFileError) as info:
        gpi.Policy.load(tmp_path / "none.NPZ", sim.course())
    assert f"no policy file at {tmp_path / 'none.NPZ.npz'} (.npz appended to" in str(info.value)
    with pytest.raises(gpi.PolicyFileError, match=r"no policy file at .*none\.npz$"):
        gpi.Policy.load(tmp_path / "none.npz", sim.course())
    for bad in ("", None, 3):
        with pytest.raises(TypeError, match=r"path must be a non-empty path"):
            gpi.Policy.load(bad, sim.course())
    for bad in (".", ".."):
        with pytest.raises(ValueError, match=rf"path must name a file, got {bad!r}"):
            gpi.cache.policy_path(bad)


_NAME = st.text(alphabet=st.sampled_from("abcXYZ019._-"), min_size=1, max_size=12).filter(
    lambda s: s not in (".", "..")
)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(name=_NAME)
def test_any_name_round_trips(tmp_path, course_policy, name):
    folder = tmp_path / "h"
    folder.mkdir(exist_ok=True)
    out = course_policy.save(folder / name)
    assert out.name.endswith(".npz") and out.parent == folder
    assert out.name in (name, name + ".npz")
    back = gpi.Policy.load(folder / name, sim.make_scenario("course", steps=20))
    assert np.array_equal(back.values, course_policy.values)
    out.unlink()
